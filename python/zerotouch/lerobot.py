"""ZeroTouch closing the gripper of a lerobot policy (the paper's deployment).

:class:`ZeroTouchGripper` wraps any lerobot policy (ACT, diffusion, ...): the arm
dimensions of each action come from the wrapped policy, and the gripper dimension is
replaced by the :class:`zerotouch.TerminationController` command computed from
ZeroTouch's estimates (``F̂z``, ``F̂*``) on the same observation.

Estimates come from a *contact model*, anything with
``predict(x, gripper, gravity) -> Prediction`` (``.wrench`` (B, 6), ``.fstar`` (B,)):

* a :class:`zerotouch.ContactDecoder` with ``visual_tokens``, a function mapping
  (B, H, W, 3) uint8 images to (B, T, 384) tokens (e.g.
  :class:`zerotouch.encoders.PatchEncoder`), so ``x`` = tokens;
* a ``zerotouch.ZeroTouch`` (encoder + decoder), given no ``visual_tokens``, so
  ``x`` = the images.

Use in lerobot's loops (``lerobot-record --policy...``, ``lerobot-eval``, or your own
``predict_action`` loop): the loops call ``preprocessor -> policy.select_action ->
postprocessor``. The controller works in the robot's units, so give the policy's
processors to the wrapper and identity processors to the loop::

    pre, post = make_pre_post_processors(policy.config, pretrained_path)
    gated = ZeroTouchGripper(policy, decoder, controller, gripper_index=-1,
                             visual_tokens=PatchEncoder(patch=16),
                             preprocessor=pre, postprocessor=post)
    action = gated.select_action(observation)   # raw observation batch
    # in record_loop / eval_policy: pass ``gated`` as the policy and
    # ``PolicyProcessorPipeline(steps=[])`` as pre- and postprocessor.

The closure starts when the wrapped policy first commands the gripper past
``close_threshold`` (its own decision to grasp); from then on the controller owns the
gripper until :meth:`ZeroTouchGripper.reset` (a new episode).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from zerotouch.errors import InvalidInputError

__all__ = ["ContactModel", "ZeroTouchGripper"]


class ContactModel(Protocol):
    """What :class:`ZeroTouchGripper` needs from a model (ContactDecoder or ZeroTouch)."""

    def predict(self, x: Any, gripper: Any, gravity: Any) -> Any:
        """Outputs with ``.wrench`` (B, 6) and ``.fstar`` (B,) for a batch."""
        ...


def _numpy(x: Any) -> NDArray[Any]:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _uint8_hwc(images: Any) -> NDArray[np.uint8]:
    """lerobot images (B, 3, H, W) float in [0, 1] (or (B, H, W, 3) uint8) -> (B, H, W, 3) uint8."""
    a = _numpy(images)
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4:
        raise InvalidInputError(f"batch image: expected (B, 3, H, W) or (B, H, W, 3), found shape {list(a.shape)}")
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a if a.shape[-1] == 3 else a.transpose(0, 2, 3, 1))
    if a.shape[1] == 3 and a.shape[-1] != 3:
        a = a.transpose(0, 2, 3, 1)
    return np.ascontiguousarray(np.clip(np.rint(a.astype(np.float64) * 255.0), 0, 255).astype(np.uint8))


class ZeroTouchGripper:
    """A lerobot policy whose gripper is closed by ZeroTouch's termination controller.

    Args:
        policy: the wrapped lerobot policy (``select_action(batch)``, ``reset()``).
        model: a :class:`ContactModel` (``ContactDecoder`` with ``visual_tokens``, or
            a ``ZeroTouch``).
        controller: a :class:`zerotouch.TerminationController` (its open/closed
            positions are in the action's gripper units).
        gripper_index: the gripper entry of the action (negative counts from the end).
        image_key: the wrist camera in the observation batch.
        state_key: the state vector in the batch.
        state_gripper_index: the measured gripper position in the state.
        gravity: where the (3,) gravity direction is: a batch key, or indices into
            the state (default: the entries after the gripper, ``(1, 2, 3)``, the
            layout of this package's datasets).
        visual_tokens: images -> tokens, for a ``ContactDecoder``; None for a
            ``ZeroTouch`` (which encodes the images itself).
        close_threshold: the closure starts when the policy's gripper command
            exceeds ``controller open position + close_threshold``.
        preprocessor, postprocessor: the policy's lerobot processors (optional;
            see the module doc).
    """

    def __init__(
        self,
        policy: Any,
        model: ContactModel,
        controller: Any,
        *,
        gripper_index: int = -1,
        image_key: str = "observation.images.wrist",
        state_key: str = "observation.state",
        state_gripper_index: int = 0,
        gravity: str | tuple[int, int, int] = (1, 2, 3),
        visual_tokens: Callable[[NDArray[np.uint8]], Any] | None = None,
        close_threshold: float = 0.05,
        preprocessor: Callable[[Any], Any] | None = None,
        postprocessor: Callable[[Any], Any] | None = None,
    ) -> None:
        for name, obj, attr in (("policy", policy, "select_action"), ("model", model, "predict"), ("controller", controller, "step")):
            if not callable(getattr(obj, attr, None)):
                raise InvalidInputError(f"{name}: expected an object with {attr}(), found {type(obj).__name__}")
        if not isinstance(gravity, str) and len(tuple(gravity)) != 3:
            raise InvalidInputError(f"gravity: expected a batch key or 3 state indices, found {gravity!r}")
        if not np.isfinite(close_threshold) or close_threshold < 0:
            raise InvalidInputError(f"close_threshold: expected a finite value >= 0, found {close_threshold}")
        self.policy = policy
        self.model = model
        self.controller = controller
        self.gripper_index = int(gripper_index)
        self.image_key = image_key
        self.state_key = state_key
        self.state_gripper_index = int(state_gripper_index)
        self.gravity = gravity if isinstance(gravity, str) else tuple(int(i) for i in gravity)
        self.visual_tokens = visual_tokens
        self.close_threshold = float(close_threshold)
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self.closing = False
        self.last_estimate: tuple[float, float] | None = None

    # lerobot's policy interface -------------------------------------------------
    @property
    def config(self) -> Any:
        """The wrapped policy's config (lerobot's loops read it)."""
        return getattr(self.policy, "config", None)

    def reset(self) -> None:
        """Start a new episode: reset the wrapped policy and the controller."""
        self.policy.reset()
        self.controller.reset()
        self.closing = False
        self.last_estimate = None

    def start_closing(self) -> None:
        """Start the closure now (e.g. on a grasp detector or an operator's signal)."""
        if not self.closing:
            self.controller.start_closing()
            self.closing = True

    def estimate(self, batch: dict[str, Any]) -> tuple[float, float, float]:
        """``(F̂z, F̂*, measured gripper)`` of the first observation of ``batch``."""
        for key in (self.image_key, self.state_key):
            if key not in batch:
                raise InvalidInputError(f"batch: expected key {key!r}, found {sorted(batch)}")
        images = _uint8_hwc(batch[self.image_key])[:1]
        state = _numpy(batch[self.state_key]).astype(np.float32)
        state = (state.reshape(1, -1) if state.ndim == 1 else state.reshape(state.shape[0], -1))[:1]
        if isinstance(self.gravity, str):
            if self.gravity not in batch:
                raise InvalidInputError(f"batch: expected key {self.gravity!r}, found {sorted(batch)}")
            gravity = _numpy(batch[self.gravity]).astype(np.float32).reshape(-1, 3)[:1]
        else:
            gravity = state[:, list(self.gravity)]
        gripper = state[:, self.state_gripper_index]
        x = self.visual_tokens(images) if self.visual_tokens is not None else images
        pred = self.model.predict(np.asarray(x, dtype=np.float32) if self.visual_tokens is not None else x, gripper, gravity)
        fz = float(np.asarray(pred.wrench).reshape(-1, 6)[0, 2])
        fstar = float(np.asarray(pred.fstar).reshape(-1)[0])
        return fz, fstar, float(gripper[0])

    def select_action(self, batch: dict[str, Any]) -> Any:
        """The wrapped policy's action with the gripper entry set by the controller.

        Args:
            batch: one observation batch (raw units; see the module doc), batch size 1.

        Returns:
            The action (same type and shape as the wrapped policy's).
        """
        obs = self.preprocessor(dict(batch)) if self.preprocessor is not None else batch
        action = self.policy.select_action(obs)
        if self.postprocessor is not None:
            action = self.postprocessor(action)
        values = _numpy(action)
        flat = values.reshape(-1, values.shape[-1])
        n = flat.shape[-1]
        if not -n <= self.gripper_index < n:
            raise InvalidInputError(f"gripper_index: expected in [{-n}, {n}), found {self.gripper_index}")
        fz, fstar, measured = self.estimate(batch)
        self.last_estimate = (fz, fstar)
        policy_gripper = float(flat[0, self.gripper_index])
        open_pos = float(self.controller.config.get("open_position", 0.0)) if hasattr(self.controller, "config") else 0.0
        if not self.closing and policy_gripper > open_pos + self.close_threshold:
            self.start_closing()
        command = float(self.controller.step(fz, fstar, measured))
        if hasattr(action, "clone"):
            out = action.clone()
            out[..., self.gripper_index] = command
            return out
        out_np = np.array(values, copy=True)
        out_np[..., self.gripper_index] = command
        return out_np
