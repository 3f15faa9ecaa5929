"""The private torch and Hydra APIs (torchbundle/_compat.py, issue 23 item 8):
each one taken away, the caller falls back and a warning names the cause."""
import logging
import types

import pytest
import torch

import torchbundle as tb
from torchbundle import _compat, compiling


@pytest.fixture
def warnings_log(monkeypatch, caplog):
    monkeypatch.setattr(_compat, "_WARNED", set())  # each test sees its own first warning
    caplog.set_level(logging.WARNING, logger="torchbundle._compat")
    return caplog


def _model():
    return tb.Model(tb.CartesianLattice(1, 1, 4, 1.0), [tb.Bending(), tb.AxialLoad(0.1)], boundary=tb.Pinned(10.0))


def _only(caplog) -> str:
    msgs = [r.getMessage() for r in caplog.records if r.name == "torchbundle._compat"]
    assert len(msgs) == 1, msgs
    return msgs[0]


def test_version():
    assert _compat.version("2.13.0+cpu") == (2, 13)
    assert _compat.version("2.7.0a0+git1234") == (2, 7)
    assert _compat.version("1.3.8") == (1, 3)
    assert _compat.version(torch.__version__) >= _compat.TORCH_FLOOR


def test_the_floor_is_the_declared_one():
    import tomllib
    from pathlib import Path

    deps = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["dependencies"]
    floor = "torch>={}.{}".format(*_compat.TORCH_FLOOR)
    assert floor in deps


def test_inductor_missing_falls_back_to_dynamo_and_says_why(monkeypatch, warnings_log):
    import torch._inductor

    monkeypatch.delattr(torch._inductor, "compile")
    assert _compat.inductor_tracer() is None
    assert _compat.inductor_tracer() is None  # once per process
    msg = _only(warnings_log)
    assert "torch._inductor.compile" in msg and f"torch {torch.__version__}" in msg and "dynamo" in msg
    model = _model()
    energy = compiling._CompiledEnergy({}, direct=True)
    energy.leaves = [(m, n) for m in model.modules() for n, b in m._buffers.items() if b is not None]
    assert energy._trace(model, model.initial_state(0), [m._buffers[n] for m, n in energy.leaves]) is None


def test_a_failed_trace_is_logged(monkeypatch, warnings_log):
    import torch.fx.experimental.proxy_tensor as proxy

    def refuse(*a, **k):
        raise RuntimeError("no fake tensors today\nsecond line")

    monkeypatch.setattr(proxy, "make_fx", refuse)
    model = _model()
    energy = compiling._CompiledEnergy({}, direct=True)
    energy.leaves = [(m, n) for m in model.modules() for n, b in m._buffers.items() if b is not None]
    assert energy._trace(model, model.initial_state(0), [m._buffers[n] for m, n in energy.leaves]) is None
    msg = _only(warnings_log)
    assert "(Bending, AxialLoad" in msg and "(RuntimeError: no fake tensors today);" in msg and "dynamo" in msg


def test_no_cache_dir_means_not_warm(monkeypatch, warnings_log):
    import torch._inductor.runtime.cache_dir_utils as cdu

    monkeypatch.delattr(cdu, "cache_dir")
    monkeypatch.setattr(compiling, "_GRAPHS", {})  # no graph of this process answers first
    assert compiling.is_warm(_model()) is False
    assert "cache_dir_utils" in _only(warnings_log)


def test_recompile_limit(warnings_log):
    new = types.SimpleNamespace(recompile_limit=8)
    _compat.raise_recompile_limit(64, new)
    assert new.recompile_limit == 64
    high = types.SimpleNamespace(recompile_limit=100)
    _compat.raise_recompile_limit(64, high)
    assert high.recompile_limit == 100  # never lowered
    assert not warnings_log.records
    old = types.SimpleNamespace(cache_size_limit=8)
    _compat.raise_recompile_limit(64, old)
    assert old.cache_size_limit == 64 and "cache_size_limit" in _only(warnings_log)


def test_no_recompile_setting_at_all(warnings_log):
    _compat.raise_recompile_limit(64, types.SimpleNamespace())
    msg = _only(warnings_log)
    assert "recompile_limit: no such setting" in msg and "stays dynamo's own" in msg


def test_compile_raises_the_process_limit(monkeypatch):
    monkeypatch.setattr(torch._dynamo.config, "recompile_limit", 8)
    tb.compile(_model())
    assert torch._dynamo.config.recompile_limit == compiling.RECOMPILE_LIMIT


def test_no_hydra_parser_skips_the_startup_checks(monkeypatch, warnings_log):
    import hydra._internal.utils as hu

    from torchbundle.app import main

    monkeypatch.delattr(hu, "get_args_parser")
    assert main.precheck(["lattice.n=-1"]) is None  # a bad value, but no checks: Hydra's run says it
    msg = _only(warnings_log)
    assert "hydra._internal.utils.get_args_parser" in msg and "hydra-core 1.3" in msg and "start-up checks" in msg
