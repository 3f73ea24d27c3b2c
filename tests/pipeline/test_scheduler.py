"""The notebooks' ``scheduler`` knob: what it accepts, and the same numbers on a dask LocalCluster.

Notebook 09's test set itself runs on a LocalCluster in ``make test`` (its ``test_parameters`` set
``scheduler: "local"``); here the knob's checks, and a falsify function's result on a cluster
against this process's, to the bit.
"""
import numpy as np
import pytest

from stewart import _validate as check
from stewart import falsify, knobs, paths
from stewart.model import paper_model
from stewart.sweep import close_schedulers, scheduler_executor


@pytest.mark.parametrize("value", [None, "local", "tcp://10.0.0.5:8786", "tls://scheduler:8786", "inproc://x"])
def test_a_scheduler_is_none_local_or_an_address(value):
    assert check.scheduler("scheduler", value) == value


@pytest.mark.parametrize("value, error, match", [
    (8786, TypeError, "scheduler must be None, \"local\" or a dask scheduler address \\(str\\), got int"),
    ("localhost:8786", ValueError, "scheduler must be None .* starting with one of"),
    ("tcp://", ValueError, "got 'tcp://'"),
    ("Local", ValueError, "got 'Local'"),
])
def test_anything_else_is_refused_naming_the_knob(value, error, match):
    with pytest.raises(error, match=match):
        check.scheduler("scheduler", value)
    with pytest.raises(error, match=match):
        scheduler_executor(value)
    with pytest.raises(error, match=match):
        knobs.robustness(**dict(paths.notebook_defaults("05_robustness"), scheduler=value))


def test_where_a_run_executes_does_not_make_it_non_default():
    defaults = paths.notebook_defaults("09_worst_case")
    assert "scheduler" in defaults and defaults["scheduler"] is None
    assert paths.is_default("09_worst_case", dict(defaults, scheduler="local"))
    assert paths.parameters_hash(dict(defaults, scheduler="local")) == paths.parameters_hash(defaults)
    assert not paths.is_default("09_worst_case", dict(defaults, seed=1))


def test_no_scheduler_is_no_executor():
    assert scheduler_executor(None) is None


def test_a_basin_on_a_local_cluster_equals_this_process_to_the_bit():
    pytest.importorskip("distributed")
    kw = dict(T=2.0, dt=1e-3, seed=3)
    here = falsify.basin(paper_model(), 1.5, 70, **kw)
    try:
        executor = scheduler_executor("local")
        there = falsify.basin(paper_model(), 1.5, 70, executor=executor, **kw)
        assert scheduler_executor("local") is not None  # the same cluster, opened once
    finally:
        close_schedulers()
    np.testing.assert_array_equal(here.x0, there.x0)
    np.testing.assert_array_equal(here.margin, there.margin)


def test_a_run_s_scheduler_is_not_asked_of_its_results(monkeypatch, tmp_path):
    # the Lab stage and make params check that a run's results record its test set; where it ran is not recorded
    from stewart.reproduction import pipeline

    monkeypatch.setattr(pipeline, "read_results", lambda nb, where: {"results": {"parameters": {"mu": 2.6}}})
    assert pipeline.parameters_not_honoured("09_worst_case", tmp_path, {"mu": 2.6, "scheduler": "local"}) == []
    assert pipeline.parameters_not_honoured("09_worst_case", tmp_path, {"mu": 2.5, "scheduler": "local"}) == \
        ["mu=2.5 (results say 2.6)"]
