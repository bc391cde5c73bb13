"""The gym env: determinism, clean resets, LeRobot-shaped observations, force hidden from proprioception."""

import sys

import numpy as np
import pytest

from lerobot_lvtg.sim.env import LVTGSimEnv, check_rendering_backend
from lerobot_lvtg.sim.experts import make_expert


def _rollout(env, seed, steps):
    obs, _ = env.reset(seed=seed)
    ctl = make_expert(env.sim_task, np.random.default_rng(seed))
    ctl.reset()
    trace = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(ctl.act())
        trace.append(obs)
        if terminated or truncated:
            break
    return trace, info


def _assert_same(a, b):
    assert len(a) == len(b)
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa["agent_pos"], ob["agent_pos"])
        for k in oa["pixels"]:
            np.testing.assert_array_equal(oa["pixels"][k], ob["pixels"][k])


@pytest.fixture(scope="module")
def env():
    e = LVTGSimEnv("fragile_grasp", image_size=64)
    yield e
    e.close()


def test_same_seed_same_observations_and_resets_are_clean(env):
    first, info1 = _rollout(env, seed=11, steps=60)
    _rollout(env, seed=12, steps=40)  # a different episode in between must leave nothing behind
    again, info2 = _rollout(env, seed=11, steps=60)
    _assert_same(first, again)
    assert info1 == info2
    other = LVTGSimEnv("fragile_grasp", image_size=64)  # and a fresh env agrees with the reused one
    fresh, _ = _rollout(other, seed=11, steps=60)
    other.close()
    _assert_same(first, fresh)
    different, _ = _rollout(env, seed=13, steps=5)
    assert not np.array_equal(different[0]["pixels"]["front"], first[0]["pixels"]["front"])


def test_observations_have_lerobot_shapes(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["pixels"]["front"].shape == (64, 64, 3)
    assert (
        obs["pixels"]["tactile_left"].shape == (48, 64, 3)
        and obs["pixels"]["tactile_right"].dtype == np.uint8
    )
    assert obs["agent_pos"].shape == (4,) and obs["agent_pos"].dtype == np.float32
    assert {"is_success", "slip", "damage", "slip_count", "damage_count", "failure"} <= set(info)
    assert env.task_description and env._max_episode_steps == 175
    raw = LVTGSimEnv("wipe", tactile="raw", wrist=True, image_size=32)
    obs, _ = raw.reset(seed=0)
    assert obs["pixels"]["tactile_left"].shape == (96, 128, 3) and obs["pixels"]["wrist"].shape == (32, 32, 3)
    raw.close()


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    e = LVTGSimEnv("pour", image_size=32)
    check_env(e, skip_render_check=True)
    e.close()


def test_grip_force_shows_in_touch_but_not_in_proprioception(env):
    """Same commands, 250 vs 1500 N/m fingers: ~6x the grip force, same joint state, different gel."""
    params = {"x": 0.0, "y": 0.0, "width": 0.036, "f_break": 100.0}
    results = []
    for k in (250.0, 1500.0):
        env.reset(seed=0, options={"params": {**params, "stiffness": k}})
        gz = env.sim_task.grasp_height()
        for t in range(40):  # descend, then close to 1.5 mm past the faces and hold still
            grip = 0.026 if t < 20 else max(0.018 - 0.0015, 0.026 - 0.0006 * (t - 19))
            obs, *_ = env.step(np.array([0.0, 0.0, gz, grip], np.float32))
        force = env.physics.pad_normal_forces().mean()
        results.append((force, obs))
    (f_soft, soft), (f_stiff, stiff) = results
    assert f_stiff > 4 * f_soft
    assert np.abs(soft["agent_pos"] - stiff["agent_pos"]).max() < 2e-4  # < 0.2 mm: no force in the state
    front = np.abs(soft["pixels"]["front"].astype(float) - stiff["pixels"]["front"]).mean()
    gel = np.abs(soft["pixels"]["tactile_left"].astype(float) - stiff["pixels"]["tactile_left"]).mean()
    assert gel > 5.0 and gel > 20 * front


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="available tasks"):
        LVTGSimEnv("juggle")
    with pytest.raises(ValueError, match="tactile"):
        LVTGSimEnv("wipe", tactile="enhanced")
    e = LVTGSimEnv("wipe", obs_type="agent_pos")
    e.reset(seed=0)
    with pytest.raises(ValueError, match="4 values"):
        e.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        e.step(np.array([0, 0, np.nan, 0]))


def test_missing_gl_library_names_the_debian_package(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setitem(sys.modules, "mujoco.osmesa", None)  # as if PyOpenGL could not load libOSMesa
    with pytest.raises(RuntimeError, match="libosmesa6"):
        check_rendering_backend()
    monkeypatch.setenv("MUJOCO_GL", "")
    with pytest.raises(RuntimeError, match="MUJOCO_GL=osmesa"):
        check_rendering_backend()


def test_renders_headless_in_a_fresh_process():
    """A fresh interpreter with MUJOCO_GL unset picks a Mesa backend and renders every camera."""
    import os
    import subprocess

    code = (
        "from lerobot_lvtg.sim.env import LVTGSimEnv\n"
        "e = LVTGSimEnv('wipe', image_size=32); o, _ = e.reset(seed=0)\n"
        "import os; print(os.environ['MUJOCO_GL'], o['pixels']['front'].std() > 1, "
        "o['pixels']['tactile_left'].mean() > 20)\n"
        "e.close()\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    backend, front_ok, tactile_ok = out.stdout.split()[-3:]
    assert backend in ("osmesa", "egl") and front_ok == "True" and tactile_ok == "True"
