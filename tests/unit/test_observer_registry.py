"""Every added observer is registered whole: one entry gives it its rows, records, metrics, status and switch.

A new observer is its class in :mod:`stewart.observers`, its kernels module (its equations and step
phases, as ``stewart/_engine/high_gain.py`` is the extended high-gain observer's) and its entry in
``stewart._engine.layout.ADDED_OBSERVERS``, from which ``simulation.EXTRA_OBSERVERS`` takes its class. These tests
fail, by the observer's kind, when one of those is missing or disagrees with another, and check for
each one what every observer must satisfy: it watches the plant (its estimates reach the state), it
changes no number of the paper's two, and the one-lane loop and the generic loop give it the same
numbers to the last bit.
"""
import importlib

import numpy as np
import pytest

from stewart import _engine as kernels
from stewart._engine import generate, layout, weave
from stewart import model, runner, simulation
from stewart.observers import ExtendedHighGainObserver

PAPER = model.paper_model()
#: An instance of each registered kind, the way a run adds it (a new kind without one fails below).
EXAMPLES = {"ehgo": ExtendedHighGainObserver(eps=0.05)}
KINDS = sorted(simulation.EXTRA_OBSERVERS)


def test_the_registrations_name_the_same_kinds():
    assert set(simulation.EXTRA_OBSERVERS) == set(kernels.ADDED_OBSERVERS)
    assert set(EXAMPLES) == set(simulation.EXTRA_OBSERVERS), "give every registered kind an example in EXAMPLES"
    for kind, cls in simulation.EXTRA_OBSERVERS.items():
        assert cls.kind == kind, f"{cls.__name__}.kind is {cls.kind!r}, registered as {kind!r}"
    assert kernels.OBSERVERS[:2] == ("second", "third")
    for kind, entry in kernels.ADDED_OBSERVERS.items():
        module = importlib.import_module(entry.kernels)
        for phase in ("observe_explicit", "observe_implicit"):
            assert getattr(module, phase).targetoptions.get("inline") == "always", (kind, phase)
        cls = simulation.EXTRA_OBSERVERS[kind]
        assert f"{cls.__module__}.{cls.__name__}" == entry.cls


@pytest.mark.parametrize("kind", KINDS)
def test_its_loop_fields_are_its_entrys_fields_and_switch(kind):
    entry, cls, obs = kernels.ADDED_OBSERVERS[kind], simulation.EXTRA_OBSERVERS[kind], EXAMPLES[kind]
    own = (*entry.fields, entry.switch)
    assert set(own) <= set(kernels.LoopConfig._fields)
    off, on = cls.loop_off(), obs.loop_config(1e-3)
    assert set(off) == set(on) == set(own)
    assert off[entry.switch] is False and on[entry.switch] is True
    # on and off must have one type, or a run with it and one without compile two loops
    for name in entry.fields:
        a, b = np.asarray(off[name]), np.asarray(on[name])
        assert (a.shape, a.dtype) == (b.shape, b.dtype), name
    assert entry.switch in weave.SWITCHES


@pytest.mark.parametrize("kind", KINDS)
def test_its_rows_records_and_status_follow_from_its_entry(kind):
    R = kernels.STATE_ROWS
    assert R[f"xhat_{kind}"] < kernels.NSTATE and R[f"z_{kind}"] < kernels.NSTATE  # carried from call to call
    assert R[f"F_{kind}"] >= kernels.NSTATE and R[f"F_{kind}"] not in kernels.SCRATCH_ROWS  # read by the next step
    assert kernels.RECORD_FIELDS[f"xhat_{kind}"] == kernels.NX
    assert kernels.RECORD_FIELDS[f"z_{kind}"] == kernels.CHANNELS
    assert len(kernels.Records._fields) == len(kernels.RECORD_FIELDS)
    code = kernels.STATUS_OF[kind]
    assert f"xhat_{kind}" in kernels.STATUS[code]
    assert len(set(kernels.STATUS_OF.values())) == len(kernels.OBSERVERS)


def test_the_rows_are_blocks_that_tile_v():
    """No two blocks overlap, none is left out, and each observer's xhat and z are blocks in its order."""
    heights = dict(layout._STATE_BLOCKS + layout._RECORD_BLOCKS + layout._WORK_BLOCKS)
    covered = np.zeros(kernels.NV, dtype=int)
    for name, at in kernels.STATE_ROWS.items():
        covered[at:at + heights[name]] += 1
    assert covered.tolist() == [1] * kernels.NV
    # the loop finds observer o's rows as ROW_XS + NX o and ROW_ZS + CHANNELS o
    xhat = [kernels.STATE_ROWS[f"xhat_{o}"] for o in kernels.OBSERVERS]
    assert xhat == [kernels.ROW_X + kernels.NX * (i + 1) for i in range(kernels.NOBS)]
    z = [kernels.STATE_ROWS[f"z_{o}"] for o in kernels.OBSERVERS]
    assert z == [kernels.ROW_ZS + kernels.CHANNELS * i for i in range(kernels.NOBS)]
    assert kernels.DIVERGENCE_ROWS == ((1, kernels.ROW_X),) + tuple(zip(kernels.STATUS_OF.values(), xhat))


def _runs(kind, **kw):
    base = simulation.simulate(PAPER, T=4.0, record_every=20, **kw)
    added = simulation.simulate(PAPER, T=4.0, record_every=20, observers={"added": EXAMPLES[kind]}, **kw)
    return base, added


@pytest.mark.parametrize("scheme", simulation.LOOP_SCHEMES)
@pytest.mark.parametrize("kind", KINDS)
def test_it_watches_the_plant_and_leaves_the_paper_observers_alone(kind, scheme):
    base, added = _runs(kind, scheme=scheme)
    for name in ("second", "third"):
        np.testing.assert_array_equal(base.estimates[name].xhat, added.estimates[name].xhat)
        np.testing.assert_array_equal(base.estimates[name].z, added.estimates[name].z)
    np.testing.assert_array_equal(base.x, added.x)  # "third" feeds the control in both
    est = added.estimates["added"]
    assert est.xhat.shape == added.x.shape and est.z.shape == (added.x.shape[0], kernels.CHANNELS)
    late = added.t > 2.0
    start = np.max(np.abs(added.x[0] - est.xhat[0]))
    assert start > 0.1  # it starts at y(0) with zero velocities
    assert np.max(np.abs(added.x[late] - est.xhat[late])) < 1e-2 * start


@pytest.mark.parametrize("kind", KINDS)
def test_the_one_lane_loop_gives_it_the_generic_loops_numbers(kind, monkeypatch):
    monkeypatch.delenv("STEWART_SPECIALIZE", raising=False)
    kw = dict(T=10.0, dt=1e-4, record_every=100, observers={"added": EXAMPLES[kind]}, feedback="added")
    spec = simulation.RunSpec.build(PAPER, **kw)
    assert runner.one_run_kernel(spec, spec.kernel_inputs()) is not generate.generic().run_linear
    fast = simulation.simulate(PAPER, **kw)
    monkeypatch.setenv("STEWART_SPECIALIZE", "0")
    assert runner.one_run_kernel(spec, spec.kernel_inputs()) is generate.generic().run_linear
    slow = simulation.simulate(PAPER, **kw)
    np.testing.assert_array_equal(fast.x, slow.x)
    np.testing.assert_array_equal(fast.estimates["added"].xhat, slow.estimates["added"].xhat)
    np.testing.assert_array_equal(fast.estimates["added"].z, slow.estimates["added"].z)
