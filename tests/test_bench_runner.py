"""The benchmark runner: unknown names (e.g. an option meant for one benchmark) are a clear error."""

from __future__ import annotations

from bench.__main__ import main


def test_unknown_benchmark_is_refused_with_the_known_names(capsys) -> None:
    assert main(["--bf16"]) == 2
    err = capsys.readouterr().err
    assert "'--bf16'" in err and "'evaluate'" in err and "python -m bench.evaluate --bf16" in err


def test_every_benchmark_module_imports() -> None:
    """A benchmark that names a removed function fails here, not only when someone runs it."""
    import importlib
    import pkgutil

    import bench

    names = [m.name for m in pkgutil.iter_modules(bench.__path__) if m.name not in ("__main__",)]
    assert {"env", "evaluate", "live", "trackers", "training"} <= set(names)
    for name in names:
        importlib.import_module(f"bench.{name}")
