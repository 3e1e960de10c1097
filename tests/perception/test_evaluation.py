"""Scoring pieces of ``tacdex eval`` checked against hand-built state sequences."""

import pytest

from tacdex.errors import InputError
from tacdex.perception.evaluation import SlipEvent, slip_event, true_contact_type
from tacdex.sim import ScriptedPress, render_scripted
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


def test_true_contact_type_follows_the_object_shape(box_edge_slide):
    # a box edge: a line wherever the simulator gives a contact line, none before contact
    _, frames = box_edge_slide
    kinds = {true_contact_type(f, tip=False) for f in frames}
    assert kinds <= {"none", "line"} and "line" in kinds
    assert all(
        true_contact_type(f, tip=False) == ("line" if f.contact_mask.any() else "none")
        for f in frames
    )
    # a sphere: a curved tip, a point; a box face: a patch
    ball = ScriptedPress("sphere", (12.0,), (0.0, 0.0, 0.0), press_m=0.5e-3, frames=4)
    face = ScriptedPress("box", (10.0, 10.0, 10.0), (0.0, 0.0, 0.0), press_m=0.3e-3, frames=4)
    last_ball = render_scripted(ball, seed=0)[-1]
    last_face = render_scripted(face, seed=0)[-1]
    assert last_ball.contact_mask.any() and last_face.contact_mask.any()
    assert true_contact_type(last_ball, tip=True) == "point"
    assert true_contact_type(last_face, tip=False) == "patch"
