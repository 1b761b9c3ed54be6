"""Controller design layer (issue 4)."""
