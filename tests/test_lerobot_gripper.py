"""ZeroTouchGripper around a real lerobot ACT policy (random init) in the MuJoCo scene."""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

import zerotouch  # noqa: E402
from zerotouch.datasets.generator import ENV_STATE, GeneratorConfig, features  # noqa: E402
from zerotouch.datasets.lerobot import STATE, WRIST  # noqa: E402
from zerotouch.encoders import bundled_encoder  # noqa: E402
from zerotouch.lerobot import ZeroTouchGripper  # noqa: E402

IMAGE = 32


def _act_policy():
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    feats = dataset_to_policy_features(features(IMAGE))
    cfg = ACTConfig(
        input_features={k: feats[k] for k in (STATE, ENV_STATE, WRIST)}, output_features={"action": feats["action"]},
        dim_model=16, n_heads=2, dim_feedforward=32, n_encoder_layers=1, n_decoder_layers=1, latent_dim=4,
        chunk_size=2, n_action_steps=2, pretrained_backbone_weights=None, device="cpu",
    )
    torch.manual_seed(0)
    policy = ACTPolicy(cfg)
    policy.eval()
    return policy


@pytest.fixture(scope="module")
def scene():
    from zerotouch._rendering import ensure_gl_backend
    from zerotouch.datasets.generator import _Recorder

    ensure_gl_backend()
    from zerotouch.sim.objects import get_object
    from zerotouch.sim.scene import GraspEnv, GraspPose

    obj = get_object("box")
    env = GraspEnv(obj, control_hz=25.0)
    pose = GraspPose(position=(0.0, 0.0, obj.half_height), yaw=0.0, tilt=0.0, roll=0.0)
    env.reset(pose, closure=env.closure_for_gap(2.0 * obj.half_width + 0.004))
    rec = _Recorder(env, GeneratorConfig(image_size=IMAGE))
    yield env, rec
    rec.close()


def _batch(frame):
    img = torch.from_numpy(frame[WRIST]).permute(2, 0, 1).float()[None] / 255.0
    return {WRIST: img, STATE: torch.from_numpy(frame[STATE])[None], ENV_STATE: torch.from_numpy(frame[ENV_STATE])[None]}


def test_gripper_comes_from_the_controller_and_the_arm_from_act(scene) -> None:
    env, rec = scene
    decoder = zerotouch.ContactDecoder.load(zerotouch.default_checkpoint_path("full"))
    encoder = bundled_encoder()
    make_ctrl = lambda: zerotouch.TerminationController(step=0.03, closed_position=1.0, open_position=0.0)  # noqa: E731
    policy = _act_policy()
    reference_policy = copy.deepcopy(policy)
    reference_ctrl = make_ctrl()
    gated = ZeroTouchGripper(policy, decoder, make_ctrl(), gripper_index=-1, visual_tokens=encoder, close_threshold=10.0)
    gated.reset()
    reference_policy.reset()
    commands = []
    command = env.closure
    for tick in range(8):
        frame = rec.frame(command)
        batch = _batch(frame)
        if tick == 2:  # the grasp decision (a detector, the operator, or the policy's own command)
            gated.start_closing()
            reference_ctrl.start_closing()
        action = gated.select_action(batch)
        with torch.no_grad():
            expected_arm = reference_policy.select_action(batch)
        assert action.shape == expected_arm.shape == (1, 4)
        torch.testing.assert_close(action[:, :3], expected_arm[:, :3], rtol=0, atol=0)
        # the gripper: the controller on the decoder's estimates of this observation
        image = frame[WRIST]
        pred = decoder.predict(encoder(image[None]), frame[STATE][None, 0], frame[STATE][None, 1:4])
        expected = reference_ctrl.step(float(pred.wrench[0, 2]), float(pred.fstar[0]), float(frame[STATE][0]))
        assert float(action[0, -1]) == pytest.approx(expected, abs=1e-6)
        command = float(action[0, -1])
        commands.append(command)
        env.step(command)
    assert gated.controller.state in ("closing", "holding")
    assert commands[-1] > commands[1]  # the controller closes once started
    gated.reset()
    assert gated.controller.state == "approach" and not gated.closing


def test_policy_command_starts_the_closure() -> None:
    class Fixed:
        config = None

        def __init__(self):
            self.calls = 0

        def select_action(self, batch):
            self.calls += 1
            return torch.tensor([[0.1, 0.2, 0.3, 0.0 if self.calls < 3 else 0.9]])

        def reset(self):
            self.calls = 0

    class Model:
        def predict(self, x, gripper, gravity):
            class P:
                wrench = np.zeros((1, 6), np.float32)
                fstar = np.array([-5.0], np.float32)
            return P()

    ctrl = zerotouch.TerminationController(step=0.1, closed_position=1.0)
    gated = ZeroTouchGripper(Fixed(), Model(), ctrl, gripper_index=3)
    batch = {WRIST: np.zeros((1, 8, 8, 3), np.uint8), STATE: np.array([[0.2, 0.0, 0.0, 1.0]], np.float32)}
    out = [gated.select_action(batch) for _ in range(4)]
    assert [ctrl.state] == ["closing"] and gated.closing
    assert float(out[0][0, 3]) == pytest.approx(0.2)  # approach: the controller holds the measured position
    assert float(out[3][0, 3]) > 0.2
    assert torch.equal(out[3][:, :3], torch.tensor([[0.1, 0.2, 0.3]]))
    with pytest.raises(zerotouch.InvalidInputError, match="batch"):
        gated.select_action({STATE: batch[STATE]})
    with pytest.raises(zerotouch.InvalidInputError, match="model"):
        ZeroTouchGripper(Fixed(), object(), ctrl)
