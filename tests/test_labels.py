"""Labels come from physics (issue 2, acceptance 4 and 7).

Every required (task, mode) pair at severity 1.0 must produce a failure whose first type is the
one the mode aims at, with its onset after the injection started and before the episode ended
(for ``drop``, within 0.5 s of the grip loss); episodes without injection must succeed. A few
seeds, physics only, robot Panda; the full 50-seed validation is ``fino-sim validate``.
"""
import pytest

import fino_sim  # noqa: F401  (selects EGL before MuJoCo loads)
from fino_sim import FailureSpec, run_episode
from fino_sim.config import MODES, TASKS

pytestmark = pytest.mark.sim
SEEDS = (0, 1)
OPTS = dict(robot="Panda", render=False, audio=False)
#: Issue 2, acceptance 4: a drop's onset within 0.5 s after the grip is lost.
DROP_ONSET_S = 0.5
PAIRS = [(task, mode) for task, modes in MODES.items() for mode in modes]
#: Pour episodes cost ~10x the others (64 free beads): one seed per pour pair keeps the suite short.
CASES = [(t, m, s) for t, m in PAIRS for s in (SEEDS if t != "pour" else SEEDS[:1])]


def describe(ep) -> str:
    return (f"{ep.task} seed={ep.seed} spec={ep.spec} label={ep.label} types={ep.failure_types} "
            f"onset={ep.onset} injection={ep.injection} duration={ep.duration} "
            f"near_miss={ep.near_miss} invalid={ep.invalid_reason} events={ep.events}")


@pytest.mark.parametrize("task,mode,seed", CASES, ids=[f"{t}-{m}-seed{s}" for t, m, s in CASES])
def test_injected_failure_is_labelled(task, mode, seed):
    spec = FailureSpec(mode, 1.0)
    ep = run_episode(task, seed, spec, **OPTS)
    info = describe(ep)
    assert not ep.invalid, info
    assert ep.spec == spec and ep.injection["mode"] == mode and ep.injection["severity"] == 1.0, info
    assert {"param", "unit", "value", "start"} <= set(ep.injection), info
    assert ep.injection["value"] == spec.magnitude(task)["value"], info
    assert ep.label == 1, f"injection gave no failure: {info}"
    assert not ep.near_miss, info
    assert ep.failure_types[0] == MODES[task][mode], f"first failure type is not {MODES[task][mode]!r}: {info}"
    start = ep.injection["start"]
    assert start is not None, f"injection never started: {info}"
    assert start < ep.onset < ep.duration, f"onset outside (injection start, episode end): {info}"
    if mode == "drop":
        assert ep.onset - start <= DROP_ONSET_S, f"drop onset {ep.onset - start:.3f} s after the grip loss: {info}"


@pytest.mark.parametrize("seed", SEEDS, ids=lambda s: f"seed{s}")
@pytest.mark.parametrize("task", list(TASKS))
def test_no_injection_succeeds(task, seed):
    ep = run_episode(task, seed, None, **OPTS)
    info = describe(ep)
    assert not ep.invalid, info
    assert ep.spec is None and ep.injection is None, info
    assert ep.label == 0, f"expert failed without injection: {info}"
    assert ep.failure_types == [] and ep.onset is None and not ep.near_miss, info


def test_clean_push_of_a_light_tall_box_does_not_topple():
    """Baxter push seed 24 (a 0.12 kg, 12.9 cm box) toppled without injection when the expert's contact
    height could be as low as 2.5 cm (validation seeds 24, 28, 34 and 44 did, at 2.55-2.8 cm)."""
    ep = run_episode("push", 24, None, robot="Baxter", render=False, audio=False)
    assert ep.label == 0 and ep.failure_types == [], describe(ep)
