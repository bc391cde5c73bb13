"""The wheel works without the checkout: build it, install it (not editable) into a fresh venv, run it elsewhere.

The fresh venv gets no dependencies of its own: a `.pth` line appends this venv's site-packages (torch,
LeRobot, ...) to its `sys.path`. A plain path line does not run the `.pth` files inside that folder, so this
venv's editable-install finder stays inactive and `lerobot_lvtg` can only come from the wheel. Every command
runs with its working directory outside the checkout. Deselect with `-m "not wheel"`.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_package import EXPECTED_REGISTRATIONS, STOCK_DISCOVERY_CODE

pytestmark = [pytest.mark.wheel, pytest.mark.slow]

REPO_ROOT = Path(__file__).resolve().parents[1]
# What a source distribution of the project holds (the wheel is built from a copy of only these).
SOURCES = ["pyproject.toml", "README.md", "lerobot_policy_lvtg.py", "lerobot_lvtg", "configs"]


def _run(cmd: list[str], cwd: Path, timeout: float = 300) -> str:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", HF_HUB_OFFLINE="1", PYTHONNOUSERSITE="1")
    env.setdefault("MUJOCO_GL", "osmesa")
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, (
        f"{cmd} failed ({out.returncode}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    )
    return out.stdout


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory) -> Path:
    """A fresh venv with only the wheel installed into it (dependencies borrowed through a `.pth` line)."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    source.mkdir()
    for name in SOURCES:
        src = REPO_ROOT / name
        if src.is_dir():
            shutil.copytree(src, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, source / name)
    # setuptools comes with LeRobot and torch, so no build isolation (and no download) is needed.
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", str(source),
          "-w", str(tmp / "dist")], cwd=tmp)  # fmt: skip
    (wheel,) = (tmp / "dist").glob("lerobot_policy_lvtg-*.whl")
    env = tmp / "wheelenv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(env)], cwd=tmp)
    python = env / "bin" / "python"
    purelib = Path(
        _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp).strip()
    )
    (purelib / "lvtg_base_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", str(wheel)], tmp
    )
    work = tmp / "work"
    work.mkdir()
    return env


def test_wheel_registers_everything_and_ships_its_data(wheel_env):
    code = STOCK_DISCOVERY_CODE + textwrap.dedent(
        """
        import lerobot_lvtg
        from lerobot_lvtg.configs import packaged_configs
        from pathlib import Path
        from lerobot_lvtg.tactile.calibration import TactileCalibration
        sim_calibrations = Path(lerobot_lvtg.__file__).parent / "sim" / "assets" / "calibration"
        cals = {p.name: TactileCalibration.load(p).content_hash() for p in sorted(sim_calibrations.glob("*.json"))}
        print(json.dumps({
            "file": lerobot_lvtg.__file__,
            **registries,
            "calibrations": cals,
            "configs": {rel: str(p) for rel, p in packaged_configs().items()},
        }))
        """
    )
    out = json.loads(
        _run([str(wheel_env / "bin" / "python"), "-c", code], wheel_env.parent / "work").splitlines()[-1]
    )
    assert Path(out["file"]).is_relative_to(wheel_env), f"imported from {out['file']}, not the wheel"
    for registry, names in EXPECTED_REGISTRATIONS.items():
        assert names <= set(out[registry]), f"{registry} registry lacks {sorted(names - set(out[registry]))}"
    assert sorted(out["calibrations"]) == ["left.json", "right.json"]  # loaded: hash, reference PNG checked
    top_level = {f"{g}/{p.name}" for g in ("policy", "robot") for p in (REPO_ROOT / "configs" / g).iterdir()}
    assert set(out["configs"]) == top_level
    for rel, path in out["configs"].items():
        assert Path(path).is_relative_to(wheel_env)
        assert Path(path).read_bytes() == (REPO_ROOT / "configs" / rel).read_bytes(), rel


def test_wheel_commands_run_outside_the_checkout(wheel_env):
    bin_dir, work = wheel_env / "bin", wheel_env.parent / "work"
    # The sim (MuJoCo scene, shipped finger calibrations, the lvtg_sim env) through its evaluation command.
    _run(
        [str(bin_dir / "lvtg-sim-eval"), "--controller=expert", "--n_episodes=1", "--output_path=eval.json"],
        work,
    )
    result = json.loads((work / "eval.json").read_text())
    assert result["controller"] == "expert" and result["completion_rate"] == 1.0, result

    # A calibration from scratch: no distortion, a reference from two frames, then the stages figure.
    frames = work / "no_contact"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(2):
        cv2.imwrite(str(frames / f"{i}.png"), rng.integers(90, 110, (48, 64, 3), dtype=np.uint8))
    cal = "--calibration=calib/finger.json"
    _run(
        [
            str(bin_dir / "lvtg-calibrate"),
            "no_distortion",
            "--image_size=[64,48]",
            "--output=calib/finger.json",
        ],
        work,
    )
    _run([str(bin_dir / "lvtg-calibrate"), "reference", cal, f"--frames={frames}", "--num_frames=2"], work)
    _run(
        [str(bin_dir / "lvtg-calibrate"), "show", cal, f"--frame={frames / '0.png'}", "--output=show.png"],
        work,
    )
    assert cv2.imread(str(work / "show.png")) is not None

    # The ready configs, written out where the README's `--config_path=configs/...` expects them.
    _run([str(bin_dir / "lvtg-configs"), "--output_dir=configs"], work)
    for group in ("policy", "robot"):
        for path in (REPO_ROOT / "configs" / group).iterdir():
            assert (work / "configs" / group / path.name).read_bytes() == path.read_bytes(), path.name
