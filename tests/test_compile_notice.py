"""The first compilation of the plant on a machine is announced once, on stderr."""

from types import SimpleNamespace

from tlw.plant import compiled


def _dispatcher(index_path, signatures=()):
    cache_file = SimpleNamespace(_index_path=str(index_path))
    return SimpleNamespace(signatures=list(signatures), _cache=SimpleNamespace(_cache_file=cache_file))


def test_announced_once_when_nothing_is_cached(tmp_path, capsys):
    fresh = _dispatcher(tmp_path / "missing.nbi")
    compiled.announce_first_build(fresh, "the plant", 20)
    compiled.announce_first_build(fresh, "the plant", 20)
    out, err = capsys.readouterr()
    assert out == ""                                   # stdout may carry JSON
    assert err.count("compiling the plant, once on this machine (about 20 s") == 1


def test_silent_when_cached_or_compiled(tmp_path, capsys):
    index = tmp_path / "kernel.nbi"
    index.write_text("")
    compiled.announce_first_build(_dispatcher(index), "the plant", 20)
    compiled.announce_first_build(_dispatcher(tmp_path / "none.nbi", ["sig"]), "the plant", 20)
    assert capsys.readouterr().err == ""


def test_the_compiled_cache_is_outside_the_package():
    import tlw
    import tlw.plant.integrate
    from pathlib import Path
    cache = Path(tlw.compiled_cache_dir())
    package = Path(tlw.plant.integrate.__file__).parent
    assert package not in cache.parents and cache != package
