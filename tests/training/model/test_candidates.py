"""Candidates in chunks: the same outputs as one batch, a stop between chunks, chunks sized to a time budget."""

import math

import numpy as np
import pytest
from bag_dynamics_training.model.bundle import load_bundle
from bag_dynamics_training.model.candidates import rollout_candidates
from bag_dynamics_training.scene import SceneState
from support import make_bundle

N, STEPS = 9, 6


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    bundle = load_bundle(make_bundle(tmp_path_factory.mktemp("candidates") / "b"))
    k = bundle.spec.num_keypoints
    rng = np.random.default_rng(0)
    keypoints = (0.1 * rng.standard_normal((k, 3))).astype(np.float32)
    spheres = (0.1 * rng.standard_normal((2, 3))).astype(np.float32)
    scene = SceneState.at_rest(keypoints, np.zeros(k, bool), spheres, np.full(2, 0.04, np.float32))
    paths = np.cumsum(0.01 * rng.standard_normal((N, STEPS + 1, 3)), axis=1).astype(np.float32)
    return bundle, scene, paths, np.full(N, 0.03, np.float32)


def _run(problem, **kwargs):
    bundle, scene, paths, radii = problem
    calls = []
    out = rollout_candidates(bundle.predictor, bundle.connectivity, 3, STEPS, scene, paths, radii,
                             check=lambda: calls.append(1), **kwargs)  # fmt: skip
    return out, len(calls)


@pytest.mark.parametrize(("kwargs", "chunks"), [
    ({}, 1),  # one batch
    ({"chunk": 4}, math.ceil(N / 4)),
    ({"chunk": 4, "chunk_seconds": 0.0}, N),  # no time to spare: one candidate at a time
    ({"chunk": 4, "chunk_seconds": 1e6}, 1 + math.ceil((N - 1) / 4)),  # one to measure, then the largest
])  # fmt: skip
def test_chunks_give_the_batch_outputs_and_a_check_before_each(problem, kwargs, chunks):
    (kp, sp), calls = _run(problem, **kwargs)
    (whole_kp, whole_sp), _ = _run(problem)
    assert kp.shape == (N, STEPS, problem[1].num_keypoints, 3)
    np.testing.assert_allclose(kp, whole_kp, atol=1e-5)
    np.testing.assert_allclose(sp, whole_sp, atol=1e-5)
    assert calls == chunks


def test_a_check_that_raises_stops_before_the_next_chunk(problem):
    bundle, scene, paths, radii = problem
    calls = []

    def check():
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        rollout_candidates(bundle.predictor, bundle.connectivity, 3, STEPS, scene, paths, radii, chunk=2, check=check)
    assert len(calls) == 2
