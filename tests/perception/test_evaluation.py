"""Scoring pieces of ``tacdex eval`` checked against hand-built state sequences."""

import pytest

from tacdex.errors import InputError
from tacdex.perception.evaluation import SlipEvent, slip_event
from tacdex.sim.frame import SlipState

N, S, P, G = (int(s) for s in (SlipState.NONE, SlipState.STICK, SlipState.PARTIAL, SlipState.GROSS))


def test_slip_event_flags_the_first_partial_call_before_the_onset():
    e = slip_event([N, S, S, P, P, G, G], [N, S, P, S, P, P, G])
    assert e == SlipEvent(onset=5, partial_phase=True, flagged=2) and e.early


def test_slip_event_without_a_partial_phase_or_an_early_call():
    # sticking straight to gross slip between two frames: no true partial-slip frame
    abrupt = slip_event([S, S, S, G, G], [S, S, S, G, G])
    assert abrupt == SlipEvent(onset=3, partial_phase=False, flagged=None)
    assert not abrupt.early
    # a partial call at or after the onset does not count as a warning
    late = slip_event([S, P, G, G], [S, S, P, G])
    assert late.partial_phase and not late.early


def test_slip_event_none_without_gross_slip_and_errors_on_bad_input():
    assert slip_event([N, S, P, P, S], [N, S, S, P, S]) is None
    with pytest.raises(InputError, match="length"):
        slip_event([S, G], [S])
