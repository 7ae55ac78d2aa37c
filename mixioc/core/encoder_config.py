"""An encoder's configuration: an observation's layout and how the encoder is fitted.

Kept apart from `mixioc.core.encoder`, which trains and applies the encoder, so that a task
whose states are observations can name its encoder without importing the fitting code; the
names are imported there too.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mixioc.core.errors import MixiocError


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """An observation's layout and the encoder's fit."""

    frame_shape: tuple[int, ...] = (32, 32)
    """One frame's shape: (height, width) for images, (d,) for a vector of readings."""
    frames: int = 2
    """Frames per observation, newest first."""
    frame_latent: int = 3
    """Numbers per frame code; z has frames * frame_latent."""
    pool: int = 2
    """Average pooling of image frames before the frame encoder (1: none)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of the frame encoder and of its decoder."""
    learning_rate: float = 3e-3
    """Adam's peak step size (cosine decay to 5%)."""
    steps: int = 3000
    """Adam steps of the autoencoder."""
    batch_size: int = 128
    """Frames per step (a smaller set is used whole)."""
    code_penalty: float = 1e-3
    """Weight of the mean squared code, which fixes the latent's scale."""
    prediction_weight: float = 0.3
    """Weight of the next frame's code predicted by a control-affine step in z (0: a plain
    autoencoder)."""
    predict_frames: bool = False
    """Score the prediction where the frames are, not in the code: the decoder's image of
    the predicted next code against the next frame (as the reconstruction is scored). Where
    a frame holds what no control moves (clutter), a code that drops it is predicted as well
    as one that keeps it, and a code that shrinks to a constant predicts nothing; in the
    code's own units both can look predictable."""
    moments: bool = False
    """Images of non-negative intensity only: beside its pooled pixels, give the frame
    encoder each frame's intensity-weighted mean position and second central moments (5
    numbers), the fixed form of a spatial soft-argmax. They move smoothly with what the
    image shows, where a pooled pixel turns on and off as an edge crosses it."""
    keypoints: int = 0
    """Images only: learned feature points per frame (0: none). Two convolutions make this
    many maps of each frame, a spatial soft-argmax reads each map as its expected (x, y)
    position, and phi reads these 2 * keypoints numbers alone; the pooled pixels (and
    moments) are then only what the decoder rebuilds. For scenes the fixed moments cannot
    summarise: several objects, or clutter beside the one that matters."""
    channels: int = 16
    """With keypoints: the first convolution's channels (5 x 5, stride 2)."""

    def __post_init__(self):
        # Lists from a user become tuples: the config is a static (hashed) part of a model.
        for name in ("frame_shape", "hidden"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))

    def validate(self) -> None:
        """Refuse settings no fit can use, with one line."""
        if not self.frame_shape or any(int(s) < 1 for s in self.frame_shape) or len(
                self.frame_shape) > 2:
            raise MixiocError(f"frame_shape must be (height, width) or (d,), got "
                              f"{self.frame_shape}")
        if self.frames < 1 or self.frame_latent < 1 or self.steps < 1 or self.batch_size < 1:
            raise MixiocError("frames, frame_latent, steps and batch_size must be at least 1")
        if self.pool < 1 or any(int(s) % self.pool for s in self.frame_shape) or (
                self.pool > 1 and len(self.frame_shape) != 2):
            raise MixiocError(f"pool {self.pool} must divide an image frame's sides "
                              f"{self.frame_shape} (and be 1 for vectors)")
        if self.moments and len(self.frame_shape) != 2:
            raise MixiocError("moments are an image's (frame_shape (height, width))")
        if self.keypoints < 0 or self.channels < 1 or (
                self.keypoints and len(self.frame_shape) != 2):
            raise MixiocError(f"keypoints ({self.keypoints}) are an image's and at least 0, "
                              f"channels ({self.channels}) at least 1")
        if self.predict_frames and self.prediction_weight == 0:
            raise MixiocError("predict_frames scores the prediction term: it needs "
                              "prediction_weight > 0")
        if not self.hidden or any(int(h) < 1 for h in self.hidden) or len(set(self.hidden)) != 1:
            raise MixiocError(f"hidden must be positive widths of one size, got {self.hidden}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0
                and np.isfinite(self.code_penalty) and self.code_penalty >= 0
                and np.isfinite(self.prediction_weight) and self.prediction_weight >= 0):
            raise MixiocError("learning_rate must be positive, code_penalty and "
                              "prediction_weight non-negative")

    @property
    def frame_dim(self) -> int:
        """Numbers per frame as observed."""
        return math.prod(int(s) for s in self.frame_shape)

    @property
    def observation_dim(self) -> int:
        """d_o: numbers per observation (the frames flattened, newest first)."""
        return self.frames * self.frame_dim

    @property
    def input_dim(self) -> int:
        """Numbers per frame after pooling, with the moments: what the decoder rebuilds, and
        what the frame encoder reads unless it reads learned keypoints."""
        return self.frame_dim // self.pool ** len(self.frame_shape) + MOMENTS * self.moments

    @property
    def phi_dim(self) -> int:
        """Numbers per frame as the frame encoder phi reads it."""
        return 2 * self.keypoints if self.keypoints else self.input_dim

    @property
    def latent_dim(self) -> int:
        """d_z."""
        return self.frames * self.frame_latent


MOMENTS = 5
"""Moments per image frame: the mean position (x, y) and the second central moments (xx, xy,
yy), in the canvas' coordinates from -1 to 1, y up."""
