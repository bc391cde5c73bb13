"""`lvtg-policy-server` on loopback, driven by LeRobot's own `RobotClient` with the `lvtg_sim` robot.

One server process (the console command's module) serves every test; each test connects its own client.
"""

import json
import logging
import os
import pickle
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from deploy_helpers import CHUNK, save_checkpoint, save_encoder

from lerobot_lvtg.sim.config_lvtg_sim_robot import LVTGSimRobotConfig, sim_tactile_cameras
from lerobot_lvtg.tactile.processor_tactile import TactileEnhanceStep

grpc = pytest.importorskip("grpc")

REPO_ROOT = Path(__file__).resolve().parents[2]
TASK = "grasp the box"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lvtg_server_ckpts")
    encoder = save_encoder(tmp / "encoder")
    return {
        mode: save_checkpoint(tmp / mode, mode, encoder_path=encoder)
        for mode in ("raw", "pretrained", "none")
    }


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """`python -m lerobot_lvtg.scripts.lvtg_policy_server` on a free loopback port (LeRobot's flags)."""
    cwd = tmp_path_factory.mktemp("lvtg_server")  # LeRobot's server writes logs/ into its working folder
    port = _free_port()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "lerobot_lvtg.scripts.lvtg_policy_server",
        f"--port={port}",
        "--fps=25",
        "--inference_latency=0",
        "--obs_queue_timeout=0.5",
    ]
    log = open(cwd / "server.out", "w")  # noqa: SIM115 - closed at teardown
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT)
    address = f"127.0.0.1:{port}"
    try:
        channel = grpc.insecure_channel(address)
        grpc.channel_ready_future(channel).result(timeout=90)  # default host: loopback
        channel.close()
        yield address
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        log.close()
        print((cwd / "server.out").read_text()[-3000:])


@pytest.fixture()
def client_logs():
    """Messages of LeRobot's `robot_client` logger (it logs refusals and then gives up)."""
    records: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: records.append(record.getMessage())
    logger = logging.getLogger("robot_client")
    logger.addHandler(handler)
    yield records
    logger.removeHandler(handler)


def _client(address, checkpoint, tmp_path, monkeypatch, name, **robot):
    monkeypatch.chdir(tmp_path)  # LeRobot's client writes logs/ into the working folder
    from lerobot.async_inference.configs import RobotClientConfig
    from lerobot.async_inference.robot_client import RobotClient

    robot_cfg = LVTGSimRobotConfig(
        id=name, task="fragile_grasp", image_size=32, seed=5, calibration_dir=tmp_path / "calib", **robot
    )
    cfg = RobotClientConfig(
        policy_type="act_lvtg",
        pretrained_name_or_path=str(checkpoint),
        robot=robot_cfg,
        actions_per_chunk=CHUNK,
        server_address=address,
        fps=25,
        aggregate_fn_name="latest_only",
        task=TASK,
    )
    return RobotClient(cfg)


def _wait(predicate, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("mode", ["raw", "pretrained", "none"])
def test_client_gets_the_in_process_actions(server, checkpoints, tmp_path, monkeypatch, mode):
    """The actions LeRobot's client receives equal LeRobot's pre -> policy -> post on the same observation,
    with the checkpoint's tactile enhancement applied on the server; the sim robot executes them."""
    from deploy_helpers import reference_chunk
    from lerobot.async_inference.helpers import map_robot_keys_to_lerobot_features

    checkpoint = checkpoints[mode]
    client = _client(server, checkpoint, tmp_path, monkeypatch, f"async_{mode}")
    receiver = threading.Thread(target=client.receive_actions, daemon=True)
    try:
        assert client.start()
        observation = client.control_loop_observation(TASK)  # the first observation goes through (must_go)
        receiver.start()
        client.start_barrier.wait()
        assert _wait(client.actions_available), "no action chunk from the server"
        with client.action_queue_lock:
            received = list(client.action_queue.queue)
        assert [a.get_timestep() for a in received] == list(range(CHUNK))
        got = torch.stack([a.get_action() for a in received])

        features = map_robot_keys_to_lerobot_features(client.robot)
        expected = reference_chunk(checkpoint, observation, features, TASK)
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        steps = [
            s["registry_name"]
            for s in json.loads((checkpoint / "policy_preprocessor.json").read_text())["steps"]
        ]
        if mode != "none":
            # The server enhanced the touch: without that step the same observation gives other actions.
            assert "lvtg_tactile_enhance" in steps and "lvtg_tactile_frame_check" in steps
            unenhanced = reference_chunk(
                checkpoint, observation, features, TASK, without_step=TactileEnhanceStep
            )
            assert (unenhanced - got).abs().max() > 1e-3
        else:
            assert "lvtg_tactile_enhance" not in steps

        state = [observation[k] for k in client.robot.action_features]
        for _ in range(CHUNK):
            client.control_loop_action()
        assert client.latest_action == CHUNK - 1
        moved = client.robot.get_observation()
        assert [moved[k] for k in client.robot.action_features] != state
    finally:
        client.stop()
        receiver.join(timeout=10)


def test_raw_frames_for_a_rectified_policy_are_refused_at_connection(
    server, checkpoints, tmp_path, monkeypatch, client_logs
):
    """96x128 raw fingers against a checkpoint trained on 48x64 rectified frames: refused before any
    observation, the reason naming the camera and both shapes; LeRobot's client then gives up."""
    client = _client(
        server,
        checkpoints["raw"],
        tmp_path,
        monkeypatch,
        "async_raw_cams",
        cameras=sim_tactile_cameras("raw"),
    )
    try:
        assert client.start() is False
    finally:
        client.stop()
    text = "\n".join(client_logs)
    assert "FAILED_PRECONDITION" in text
    for part in (
        "'tactile_left'",
        "observation.images.tactile_left",
        "raw frames of shape (96, 128, 3)",
        "rectified frames of shape (48, 64, 3)",
    ):
        assert part in text, text


def test_enhanced_frames_for_a_rectified_policy_are_refused_before_any_action(
    server, checkpoints, tmp_path, monkeypatch, client_logs
):
    """Same size, other representation: refused at the first observation; no action reaches the robot."""
    client = _client(
        server,
        checkpoints["raw"],
        tmp_path,
        monkeypatch,
        "async_enhanced_cams",
        cameras=sim_tactile_cameras("enhanced"),
    )
    receiver = threading.Thread(target=client.receive_actions, daemon=True)
    try:
        assert client.start()
        client.control_loop_observation(TASK)
        receiver.start()
        client.start_barrier.wait()
        assert _wait(lambda: any("enhanced frames of shape (48, 64, 3)" in m for m in client_logs))
        assert not client.actions_available()
    finally:
        client.stop()
        receiver.join(timeout=10)
    text = "\n".join(client_logs)
    assert "observation.images.tactile_left" in text and "rectified frames of shape (48, 64, 3)" in text


@pytest.mark.parametrize(
    ("change", "field", "code"),
    [
        ({"policy_type": "act_lvtgx"}, "`policy_type`: 'act_lvtgx' is not served", "INVALID_ARGUMENT"),
        ({"policy_type": "act"}, "`policy_type`: the checkpoint", "INVALID_ARGUMENT"),
        (
            {"pretrained_name_or_path": "/nonexistent/ckpt"},
            "`pretrained_name_or_path`: folder",
            "INVALID_ARGUMENT",
        ),
    ],
)
def test_bad_policy_instructions_are_refused_by_name(server, checkpoints, change, field, code):
    from deploy_helpers import sim_dataset_features
    from lerobot.async_inference.helpers import RemotePolicyConfig
    from lerobot.transport import services_pb2, services_pb2_grpc

    specs = RemotePolicyConfig("act_lvtg", str(checkpoints["raw"]), sim_dataset_features(), CHUNK, "cpu")
    specs = replace(specs, **change)
    with grpc.insecure_channel(server) as channel:
        stub = services_pb2_grpc.AsyncInferenceStub(channel)
        stub.Ready(services_pb2.Empty())
        with pytest.raises(grpc.RpcError) as e:
            stub.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(specs)))
    assert e.value.code().name == code
    assert field in e.value.details()


@pytest.mark.parametrize(
    ("reads_previous", "option"),
    [
        ({"relative_action_anchor": "previous_action"}, "`relative_action_anchor='previous_action'`"),
        ({"previous_action_token": True}, "`previous_action_token=true`"),
        ({"tactile_previous_frame": True}, "`tactile_previous_frame=true`"),
    ],
)
def test_a_policy_that_reads_the_previous_step_is_refused_by_name(
    server, checkpoints, tmp_path, reads_previous, option
):
    """Async inference sends observations as the client chooses: a checkpoint that needs the previous
    command or the previous step's tactile frames is refused before it is loaded, the reason naming the
    option."""
    import shutil

    from deploy_helpers import sim_dataset_features
    from lerobot.async_inference.helpers import RemotePolicyConfig
    from lerobot.transport import services_pb2, services_pb2_grpc

    anchored = tmp_path / "anchored"
    shutil.copytree(checkpoints["raw"], anchored)
    config = json.loads((anchored / "config.json").read_text())
    config.update(relative_action_joints=["gripper"], **reads_previous)
    (anchored / "config.json").write_text(json.dumps(config))
    specs = RemotePolicyConfig("act_lvtg", str(anchored), sim_dataset_features(), CHUNK, "cpu")
    with grpc.insecure_channel(server) as channel:
        stub = services_pb2_grpc.AsyncInferenceStub(channel)
        stub.Ready(services_pb2.Empty())
        with pytest.raises(grpc.RpcError) as e:
            stub.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(specs)))
    assert e.value.code().name == "INVALID_ARGUMENT"
    assert option in e.value.details()


def test_default_host_is_loopback(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # importing LeRobot's server writes logs/ into the working folder
    from lerobot.async_inference.configs import PolicyServerConfig

    from lerobot_lvtg.scripts.lvtg_policy_server import LVTGPolicyServerConfig

    assert LVTGPolicyServerConfig().host == "127.0.0.1"
    assert PolicyServerConfig().host == "localhost"  # LeRobot's default, which we do not rely on


@pytest.mark.parametrize(("arg", "field"), [("--port=70000", "Port must be between"), ("--fps=abc", "fps")])
def test_bad_server_flags_are_refused_in_one_line(arg, field, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    from lerobot_lvtg.scripts import lvtg_policy_server
    from lerobot_lvtg.utils.errors import USAGE_EXIT_CODE

    monkeypatch.setattr(sys, "argv", ["lvtg-policy-server", arg])
    assert lvtg_policy_server.main.run() == USAGE_EXIT_CODE
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("lvtg-policy-server: error:") and field in last
