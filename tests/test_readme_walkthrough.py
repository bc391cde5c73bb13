"""The README's walkthrough (calibrate -> record -> pretrain -> train -> deploy), run as it is written.

Every block marked ``<!-- walkthrough:<stage> -->`` in README.md is read from the file, split into commands
the way a shell splits them (backslash-newline joined, quotes and ``#`` comments handled by `shlex`,
``$NAME`` expanded from the block's own ``NAME=...`` lines) and run in order, each as a subprocess of the
installed console script, from one empty folder. A command the test does not know, or one the README
dropped, fails `test_readme_blocks_are_the_commands_this_test_runs`, so the README cannot drift from what
runs. The only changes are the flags of `OVERRIDES`, appended after the README's own (LeRobot's parser keeps
the last value), which shrink the run to CPU-test size, and the server port (a free one for 8080).

The captures a lab takes with its fingers (checkerboard views, a gel frame, no-contact frames, a press) are
rendered with the sim fingers' camera model, so stage 1 can be checked against the true calibration.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from lerobot_lvtg.sim.fingers import FingerCamera, no_contact_frames, sim_finger_calibration

REPO_ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SECTION = "## From bolting on the fingers to a deployed policy (walkthrough)"
BLOCK = re.compile(r"<!-- walkthrough:([\w-]+) -->\n```shell\n(.*?)```", re.S)

# The commands of each block, in order, by program (and subcommand); "NAME=" is a shell variable.
CALIBRATE = ["lvtg-calibrate intrinsics", "lvtg-calibrate roi", "lvtg-calibrate roi",
             "lvtg-calibrate reference", "lvtg-calibrate show"]  # fmt: skip
STAGES = {
    "calibrate-left": CALIBRATE,
    "calibrate-right": CALIBRATE,
    "record": ["FINGERS=", "lvtg-record"],
    "pretrain": ["lvtg-pretrain"],
    "train": ["lerobot-train"],
    "deploy-sync": ["lerobot-rollout"],
    "deploy-async": ["lvtg-policy-server", "python -m lerobot.async_inference.robot_client"],
}
CHUNK = 5
# What the test appends to each README command: smaller sizes, no sounds, a short server queue timeout.
SMALL_ROBOT = ["--robot.image_size=32"]
OVERRIDES = {
    "lvtg-record": [*SMALL_ROBOT, "--dataset.num_episodes=2", "--dataset.episode_time_s=1.5",
                    "--play_sounds=false"],
    "lvtg-pretrain": ["--steps=2", "--batch_size=4", "--save_freq=2", "--num_workers=0", "--log_freq=1",
                      "--encoder.visual_image_size=[16,16]", "--encoder.tactile_image_size=[16,16]",
                      "--encoder.embed_dim=16", "--eval.enable=false", "--progress_bar=false"],
    "lerobot-train": ["--steps=2", "--save_freq=2", "--batch_size=2", "--num_workers=0", "--log_freq=1",
                      "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
                      "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
                      "--policy.n_vae_encoder_layers=1", "--policy.latent_dim=8",
                      f"--policy.chunk_size={CHUNK}"],
    "lerobot-rollout": [*SMALL_ROBOT, "--dataset.num_episodes=1", "--dataset.episode_time_s=2"],
    "lvtg-policy-server": ["--obs_queue_timeout=0.5"],
    # Short sim episodes: the robot logs each one that ends, which shows it executed the server's actions.
    "python -m lerobot.async_inference.robot_client": [*SMALL_ROBOT, "--robot.episode_length=3",
                                                       f"--actions_per_chunk={CHUNK}"],
}  # fmt: skip
TRAIN_CKPT = Path("outputs/train/lvtg_grasp/checkpoints/last/pretrained_model")
ENCODER_CKPT = Path("outputs/lvtg_encoder/checkpoints/last/pretrained_model")
SHELL_OPERATORS = {"|", "||", "&", "&&", ";", ">", "<", ">>"}


@dataclass
class Command:
    name: str  # the program, with its subcommand for lvtg-calibrate ("lvtg-calibrate roi")
    argv: list[str]  # as the shell passes them, before `OVERRIDES`
    text: str  # the README line(s), for messages


def _expand(token: str, variables: dict[str, str], where: str) -> str:
    def value(m: re.Match) -> str:
        name = m.group(1) or m.group(2)
        if name not in variables:
            raise AssertionError(f"{where}: ${name} is not set by an earlier walkthrough line")
        return variables[name]

    return re.sub(r"\$\{(\w+)\}|\$(\w+)", value, token)


def _command_name(argv: list[str]) -> str:
    if argv[0] == "python" and argv[1:2] == ["-m"]:
        return " ".join(argv[:3])
    if argv[0] == "lvtg-calibrate":
        return " ".join(argv[:2])
    return argv[0]


def parse_blocks(readme: str) -> dict[str, list[Command | tuple[str, str]]]:
    """Stage -> its commands (and ``(NAME, value)`` variable assignments), as a POSIX shell reads them.

    Variables are expanded in order across blocks, as in one shell session. Only simple commands are
    allowed: pipes, `&&`, redirections or `$(...)` would be run differently here than by a shell.
    """
    stages: dict[str, list] = {}
    variables: dict[str, str] = {}
    for stage, body in BLOCK.findall(readme):
        assert stage not in stages, f"two README blocks are marked walkthrough:{stage}"
        items: list = []
        for line in body.replace("\\\n", "").splitlines():
            tokens = shlex.split(line, comments=True)
            if not tokens:
                continue
            where = f"walkthrough:{stage}: {line.strip()[:60]}"
            assert not SHELL_OPERATORS & set(tokens) and "$(" not in line, f"{where}: not a simple command"
            assignment = re.fullmatch(r"([A-Za-z_]\w*)=(.*)", tokens[0], re.S)
            if assignment and len(tokens) == 1:
                name, value = assignment.groups()
                variables[name] = _expand(value, variables, where)
                items.append((name, variables[name]))
                continue
            argv = [_expand(t, variables, where) for t in tokens]
            items.append(Command(_command_name(argv), argv, line.strip()))
        stages[stage] = items
    return stages


def _signature(item) -> str:
    return f"{item[0]}=" if isinstance(item, tuple) else item.name


@pytest.fixture(scope="module")
def blocks() -> dict[str, list]:
    return parse_blocks((REPO_ROOT / "README.md").read_text())


def test_readme_blocks_are_the_commands_this_test_runs(blocks):
    """The README's walkthrough is exactly what the stage tests below run: no more, no less, in order."""
    readme = (REPO_ROOT / "README.md").read_text()
    section = readme.split(f"\n{SECTION}\n", 1)[1].split("\n## ", 1)[0]
    fences = section.count("```") // 2
    assert fences == len(BLOCK.findall(section)) == len(STAGES), (
        f"the walkthrough section has {fences} code blocks, {len(BLOCK.findall(section))} of them marked "
        "<!-- walkthrough:... -->: every block of the walkthrough must be marked and run here"
    )
    assert list(blocks) == list(STAGES), "walkthrough blocks (or their order) changed in README.md"
    for stage, expected in STAGES.items():
        assert [_signature(i) for i in blocks[stage]] == expected, (
            f"walkthrough:{stage} in README.md runs {[_signature(i) for i in blocks[stage]]}; this test "
            f"knows {expected}: add the new command to STAGES (and its checks) or fix the README"
        )
    for command in (i for items in blocks.values() for i in items if isinstance(i, Command)):
        assert command.name in OVERRIDES or command.name.startswith("lvtg-calibrate "), command.name
        if command.argv[0] != "python":
            assert (BIN / command.argv[0]).is_file(), f"{command.argv[0]} is not an installed command"


def test_parser_reads_a_block_as_a_shell_does():
    text = (
        '<!-- walkthrough:x -->\n```shell\nA="{a: 1, \\\nb: 2}"\n'
        'cmd --x="$A" --y=\'["g"]\' \\\n    --z=1   # a comment\n```\n'
    )
    (assignment, command) = parse_blocks(text)["x"]
    assert assignment == ("A", "{a: 1, b: 2}")
    assert command.argv == ["cmd", "--x={a: 1, b: 2}", '--y=["g"]', "--z=1"]
    for bad in ("cmd --x=1 | tee log", "cmd --x=$UNSET"):
        with pytest.raises(AssertionError):
            parse_blocks(f"<!-- walkthrough:x -->\n```shell\n{bad}\n```\n")


# Running the stages ---------------------------------------------------------------------------------


class Walkthrough:
    """One empty folder, the environment of the shell, and the commands run so far (for messages)."""

    def __init__(self, root: Path):
        self.root = root
        self.env = {
            **os.environ,
            "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
            "HF_HUB_OFFLINE": "1",
            "HF_LEROBOT_HOME": str(root / "hf"),
            "WANDB_MODE": "disabled",
            "OMP_NUM_THREADS": "1",  # one policy chunk takes ~0.06 s with one thread, up to 2 s with two
            "MKL_NUM_THREADS": "1",
        }

    def argv(self, command: Command, replace: dict[str, str] | None = None) -> list[str]:
        argv = [*command.argv, *OVERRIDES.get(command.name, [])]
        for old, new in (replace or {}).items():
            argv = [a.replace(old, new) for a in argv]
        program = sys.executable if argv[0] == "python" else str(BIN / argv[0])
        return [program, *argv[1:]]

    def run(self, command: Command, timeout: int = 300) -> subprocess.CompletedProcess:
        out = subprocess.run(
            self.argv(command), cwd=self.root, env=self.env, capture_output=True, text=True, timeout=timeout
        )
        assert out.returncode == 0, f"{command.text}\nfailed ({out.returncode}):\n{out.stderr[-4000:]}"
        return out

    def run_stage(self, items: list) -> list[subprocess.CompletedProcess]:
        return [self.run(i) for i in items if isinstance(i, Command)]


def _write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))


def write_captures(root: Path) -> None:
    """What a lab captures per finger, rendered by the sim finger: 20 checkerboard views (LeRobot's default
    board of 7x10 squares of 15 mm), a gel frame, 10 no-contact frames and a press."""
    for finger in ("left", "right"):
        cam = FingerCamera(finger)
        folder = root / "captures" / finger
        rng = np.random.default_rng(0)
        for i in range(20):
            rvec = np.array([rng.uniform(-0.45, 0.45), rng.uniform(-0.45, 0.45), rng.uniform(-0.2, 0.2)])
            rot, _ = cv2.Rodrigues(rvec)
            centre = np.array([rng.uniform(-8, 8), rng.uniform(-6, 6), rng.uniform(75, 90)])  # mm
            tvec = -rot @ np.array([75.0, 52.5, 0.0]) + centre
            board = cam.render_checkerboard(rvec, tvec, squares=(10, 7), square=15.0)
            _write_png(folder / "board" / f"board_{i:02d}.png", board)
        frames = no_contact_frames(finger, 11, seed=1)
        _write_png(folder / "gel.png", frames[0])
        for i, frame in enumerate(frames[1:]):
            _write_png(folder / "no_contact" / f"frame_{i:02d}.png", frame)
        press = np.zeros((48, 64), np.float32)
        press[18:32, 20:44] = 0.0008  # a 0.8 mm deep press
        _write_png(folder / "press.png", cam.render_raw(press, np.random.default_rng(2)))


@pytest.fixture(scope="module")
def walkthrough(tmp_path_factory) -> Walkthrough:
    root = tmp_path_factory.mktemp("walkthrough")
    write_captures(root)
    return Walkthrough(root)


@pytest.fixture(scope="module")
def calibrated(walkthrough, blocks) -> Walkthrough:
    for stage in ("calibrate-left", "calibrate-right"):
        walkthrough.run_stage(blocks[stage])
    return walkthrough


@pytest.fixture(scope="module")
def recorded(calibrated, blocks) -> Walkthrough:
    calibrated.run_stage(blocks["record"])
    return calibrated


@pytest.fixture(scope="module")
def pretrained(recorded, blocks) -> Walkthrough:
    recorded.run_stage(blocks["pretrain"])
    return recorded


@pytest.fixture(scope="module")
def trained(pretrained, blocks) -> Walkthrough:
    pretrained.run_stage(blocks["train"])
    return pretrained


@pytest.mark.slow
def test_1_calibrate_both_fingers(calibrated):
    from lerobot_lvtg.tactile.calibration import TactileCalibration
    from lerobot_lvtg.tactile.rectify import composed_maps

    for finger in ("left", "right"):
        cal = TactileCalibration.load(calibrated.root / "calib" / f"tactile_{finger}.json")  # validates
        truth = sim_finger_calibration(finger)
        assert cal.distortion_model == "fisheye" and cal.image_size == (128, 96) and cal.roi_size == (64, 48)
        assert cal.reference is not None and abs(cal.alpha - truth.alpha) < 0.1
        # The README's corners, on the intrinsics fitted from the captures, rectify like the true model.
        err = np.abs(np.stack(composed_maps(cal)) - np.stack(composed_maps(truth)))
        assert err.max() < 1.0, f"{finger}: rectification map off by {err.max():.2f} px"
        assert np.abs(cal.reference.astype(float) - truth.reference).mean() < 2.5
        for png in (f"captures/{finger}/undistorted.png", f"calib/tactile_{finger}_pipeline.png"):
            assert (calibrated.root / png).read_bytes()[:4] == b"\x89PNG", png


@pytest.mark.slow
def test_2_record_stores_tactile_losslessly_with_these_calibrations(recorded):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_lvtg.datasets.tactile_calibration import load_dataset_calibrations
    from lerobot_lvtg.tactile.calibration import TactileCalibration

    root = recorded.root / "data" / "lvtg_grasp"
    ds = LeRobotDataset("local/lvtg_grasp", root=root)
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames >= 10 and ds.meta.fps == 25
    features = ds.meta.features
    assert features["observation.images.front"]["dtype"] == "video"
    for cam in ("tactile_left", "tactile_right"):
        assert features[f"observation.images.{cam}"]["dtype"] == "image"  # PNG
        assert tuple(features[f"observation.images.{cam}"]["shape"][:2]) == (48, 64)
    stored = load_dataset_calibrations(root)
    for cam in ("tactile_left", "tactile_right"):
        made = TactileCalibration.load(recorded.root / "calib" / f"{cam}.json")
        assert stored[cam].content_hash() == made.content_hash()
    assert (root / "meta" / "lvtg_calibration" / "index.json").is_file()
    assert ds[0]["observation.images.tactile_left"].shape == (3, 48, 64)


@pytest.mark.slow
def test_3_pretrain_writes_an_encoder_of_the_recorded_fingers(pretrained):
    from lerobot_lvtg.encoder.modeling_lvtg_encoder import LVTGEncoder
    from lerobot_lvtg.tactile.calibration import TactileCalibration

    encoder = LVTGEncoder.from_pretrained(pretrained.root / ENCODER_CKPT)
    made = {
        f"observation.images.{cam}": TactileCalibration.load(pretrained.root / "calib" / f"{cam}.json")
        for cam in ("tactile_left", "tactile_right")
    }
    assert encoder.config.tactile_representation == "enhanced"
    assert encoder.config.tactile_calibration_hashes == {k: c.content_hash() for k, c in made.items()}


@pytest.mark.slow
def test_4_train_writes_an_act_lvtg_checkpoint_with_the_encoder(trained):
    config = json.loads((trained.root / TRAIN_CKPT / "config.json").read_text())
    assert config["type"] == "act_lvtg" and config["tactile_mode"] == "pretrained"
    assert (config["n_action_steps"], config["temporal_ensemble_coeff"]) == (1, 0.01)
    assert config["relative_action_joints"] == ["gripper"]
    assert (trained.root / TRAIN_CKPT / "model.safetensors").is_file()


@pytest.mark.slow
def test_5a_deploy_sync_rollout_records_the_policy_driving(trained, blocks):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    trained.run_stage(blocks["deploy-sync"])
    ds = LeRobotDataset("local/rollout_lvtg_grasp", root=trained.root / "data" / "rollout_lvtg_grasp")
    assert ds.meta.total_episodes == 1 and ds.meta.total_frames >= 2  # real-time paced, minus CPU time
    assert ds.meta.features["observation.images.tactile_left"]["dtype"] == "image"
    actions = np.stack([ds[i]["action"].numpy() for i in range(ds.meta.total_frames)])
    assert np.isfinite(actions).all() and np.abs(actions).max() > 1e-3


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(path: Path, pattern: str, proc: subprocess.Popen, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if re.search(pattern, path.read_text(errors="replace")):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.2)
    return False


@pytest.mark.slow
def test_5b_deploy_async_client_executes_the_servers_actions(trained, blocks):
    """The server in the background on a free loopback port (8080 in the README); the client until its sim
    robot has finished episodes driven by the server's action chunks, then Ctrl-C."""
    server_cmd, client_cmd = (i for i in blocks["deploy-async"] if isinstance(i, Command))
    port = {"8080": str(_free_port())}
    logs = {name: trained.root / f"{name}.out" for name in ("server", "client")}
    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, command in (("server", server_cmd), ("client", client_cmd)):
            with open(logs[name], "w") as log:
                procs[name] = subprocess.Popen(
                    trained.argv(command, port), cwd=trained.root, env=trained.env, stdout=log,
                    stderr=subprocess.STDOUT,
                )  # fmt: skip
            if name == "server":
                assert _wait_for(
                    logs["server"], r"PolicyServer started on 127\.0\.0\.1", procs["server"], 90
                ), logs["server"].read_text()[-3000:]
        ended = r"lvtg_sim episode ended: .*\n(?:.|\n)*lvtg_sim episode ended: "  # two episodes
        assert _wait_for(logs["client"], ended, procs["client"], 120), logs["client"].read_text()[-4000:]
        before_ctrl_c = logs["client"].read_text()  # stopping cancels the client's open gRPC calls
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)  # Ctrl-C, as in the terminal
        for proc in procs.values():
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    server = logs["server"].read_text()
    assert re.search(r"Action chunk #\d+ generated", server), server[-3000:]
    assert not re.search(r"Error|Traceback", before_ctrl_c), before_ctrl_c[-4000:]
    marker = "lvtg_sim episode ended: "
    episodes = [json.loads(line.split(marker, 1)[1]) for line in before_ctrl_c.splitlines() if marker in line]
    assert len(episodes) >= 2 and all(1 <= e["step"] <= 3 for e in episodes), episodes
    assert [e["seed"] for e in episodes] == list(
        range(episodes[0]["seed"], episodes[0]["seed"] + len(episodes))
    )
