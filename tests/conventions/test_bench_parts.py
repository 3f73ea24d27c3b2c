"""make bench's command line and its C baselines' cache: the parts it runs, and a build never served stale."""
import shutil

import pytest

from benchmarks import run


def test_an_unknown_part_is_refused_by_name_before_any_work(capsys, monkeypatch):
    ran = []
    monkeypatch.setattr(run, "PARTS", {k: (lambda k=k: ran.append(k)) for k in run.PARTS})
    with pytest.raises(SystemExit) as e:
        run.main(["ensemble", "ensembel"])
    assert e.value.code == 2 and not ran
    assert "unknown part 'ensembel'" in capsys.readouterr().err


def test_the_parts_named_run_in_the_bench_order_and_none_runs_them_all(monkeypatch):
    ran = []
    monkeypatch.setattr(run, "PARTS", {k: (lambda k=k: ran.append(k)) for k in run.PARTS})
    assert run.main(["startup", "ensemble"]) == 0
    assert ran == ["ensemble", "startup"]
    ran.clear()
    run.main([])
    assert ran == ["paper", "derived", "ensemble", "platform", "heldout", "search", "falsification", "startup"]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc: make bench cannot build its C baselines here")
def test_a_c_baseline_is_rebuilt_for_another_cpu_or_compiler_and_reused_otherwise(tmp_path, monkeypatch):
    monkeypatch.setattr(run.paths, "BUILD", tmp_path)
    toolchain = {"now": b"gcc A\0flags : avx2"}
    monkeypatch.setattr(run, "_toolchain", lambda: toolchain["now"])
    run._lib("closed_loop", ["-O0"])
    (first,) = (tmp_path / "bench").glob("*.so")
    built = first.stat().st_mtime_ns
    run._lib("closed_loop", ["-O0"])  # the same inputs: loaded, not built again
    assert list((tmp_path / "bench").glob("*.so")) == [first] and first.stat().st_mtime_ns == built
    toolchain["now"] = b"gcc A\0flags : avx2 avx512f"  # another CPU: a -march=native build of its own
    run._lib("closed_loop", ["-O0"])
    run._lib("closed_loop", ["-O1"])  # other flags too
    assert len(list((tmp_path / "bench").glob("*.so"))) == 3
    assert not list((tmp_path / "bench").glob("*.part*"))  # each written under another name, then moved
