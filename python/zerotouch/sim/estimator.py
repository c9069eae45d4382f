"""The learned closed-loop estimator: wrist camera -> frozen encoder -> Rust decoder.

:class:`DecoderEstimator` is the ``estimator(obs) -> (fz_hat, fstar_hat)`` of the
``estimator`` method (:mod:`zerotouch.sim.methods`) for a trained
:class:`zerotouch.ContactDecoder`: it renders the trial environment's wrist
camera, encodes the image and runs the decoder on (tokens, closure, gravity). It
reads no privileged field of the observation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from zerotouch._core import ContactDecoder

__all__ = ["DecoderEstimator", "ImageEncoder"]


class ImageEncoder(Protocol):
    """A frozen image encoder: (H, W, 3) uint8 image -> (T, D) visual tokens."""

    def __call__(self, images: Any) -> NDArray[Any]: ...


class DecoderEstimator:
    """Closed-loop estimator for :mod:`zerotouch.sim`: wrist camera -> ``(F̂z, F̂*)``.

    Args:
        decoder: a loaded :class:`zerotouch.ContactDecoder`.
        encoder: the frozen encoder the decoder was trained with (e.g.
            :class:`zerotouch.encoders.PatchEncoder`).
        image_size: rendered image side (pixels), as in the training data.
    """

    def __init__(self, decoder: ContactDecoder, encoder: ImageEncoder, image_size: int = 64) -> None:
        self.decoder = decoder
        self.encoder = encoder
        self.image_size = int(image_size)
        self._env: Any = None
        self._renderer: Any = None

    def reset(self, trial: Any) -> None:
        """Drop the renderer of the previous trial's environment."""
        self.close()

    def close(self) -> None:
        """Release the renderer."""
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None
        self._env = None

    def __call__(self, obs: dict[str, Any]) -> tuple[float, float]:
        """Return ``(fz_hat, fstar_hat)`` in N for one observation."""
        from zerotouch.sim.scene import WRIST_CAMERA, make_renderer

        env = obs["env"]
        if env is not self._env:
            self.close()
            self._renderer = make_renderer(env.model, self.image_size)
            self._env = env
        self._renderer.update_scene(env.data, camera=WRIST_CAMERA)
        tokens = np.asarray(self.encoder(self._renderer.render()), np.float32)[None]
        p = self.decoder.predict(tokens, np.array([obs["gripper"]], np.float32), np.asarray(obs["gravity"], np.float32)[None])
        return float(p.wrench[0, 2]), float(p.fstar[0])
