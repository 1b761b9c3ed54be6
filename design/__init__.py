"""Controller design layer: from models to controllers verified on the nonlinear plant."""
