"""NewtonianVAE and Conditional NewtonianVAE (Eq. 1-4 of the paper) in PyTorch.

One class serves both models: `condition_size = 0` is the plain NewtonianVAE, `condition_size = K`
the Conditional NewtonianVAE with a one-hot object condition C of size K.

- Encoder q(x_t | I_t, C): the reference conv stack (32, 64, 128, 256 channels, k4 s2, ReLU), the
  flattened features concatenated with C, linear heads for the mean and the softplus scale.
- Decoder p(I_t | x_t, C): a spatial-broadcast decoder. [x_t, C] is tiled over an (H/s, W/s) grid
  with two coordinate channels, passed through two 3x3 convs, then upsampled by log2(s)
  transposed convs (s = `decoder_downsample`; s = 1 is the reference decoder at full resolution).
  Gaussian likelihood with sigma_I = 1 on images scaled to [-0.5, 0.5].
  Default s = 4, 64 channels, chosen by timing each grid to a good held-out latent
  (benchmarks/train_throughput.py; the figures are in docs/history.md): the reference s = 1 costs
  191 MMAC per image, s = 4 21.5 MMAC. Cheaper grids train faster per step but learn position more
  slowly, so s = 4 is the fastest to a good latent.
- Transition p(x_{t+1} | x_t, u_t; v_t) = N(x_t + dt v_{t+1}, sigma_tr^2), with
  v_{t+1} = v_t + dt (A x_t + B v_t + C_u u_t), sigma_tr learned. It never sees the condition.
  Our action is an end-effector displacement per control step (a velocity command, not a force),
  so A = 0 and C_u = 1/dt fix the latent's scale and axes to the action's (with dt = 1 one latent
  unit is one full-scale action step). The forms differ in B:
  "fixed": B = -1/dt, so v_{t+1} = u_t and x_{t+1} = x_t + dt u_t (the displacement is the action).
  "damped" (default): B learned per axis, v_{t+1} = p v_t + u_t with persistence p = 1 + dt B in
  (0, 1). The simulated UR5e does not move by exactly the commanded step: its OSC lags and the
  collector's actions are correlated, so on the simulated data the displacement follows the last
  velocity far better than the action alone (the fit is in docs/history.md).
  "learned": [A, log(-B), log C_u] = diag f(x_t, v_t, u_t), f a small MLP (original NewtonianVAE);
  a latent larger than the action first maps u_t through a learned linear layer.
  "acceleration": the first author's conditional experiments, A = 0, B = 0, C_u = I:
  v_{t+1} = v_t + dt u_t, x_{t+1} = x_t + dt v_{t+1}, i.e. u_t is an acceleration (the paper's
  Eq. (3) as its code ran it; docs/paper_variant.md). Note "fixed" is NOT that form: it is B = -1/dt,
  C_u = 1/dt, which makes u_t the displacement per step.
  Damped is the default: on the simulated data it gives the best held-out latent, with or without
  the x_0 prior below. On synthetic data (persistence 0 by construction) damped and fixed learn
  equally fast; learned needs several times the epochs (and may not get there with a coarser
  decoder: its C_u can shrink, which makes the KL cheap without tracking position). The figures
  are in docs/history.md.
- What u_t is (`TrainConfig.transition_input`): "commanded", the action sent (the paper's Eq. 3),
  or "achieved", the move the gripper made in that step in action units
  (`SequenceDataset.achieved_steps`, read from the arm's own pose, not from the object). With
  "achieved" and the fixed form the transition is the exact kinematics of the pose error: on the
  paper profile's 4-D walks, x = -pose error / action scale follows it to round-off, while the
  commanded actions explain each step's move only in part (least in y). A latent that follows the
  transition
  then moves one unit per full-scale step of every object; with the commanded actions the slack
  let each object's latent take its own scale (docs/fourdof.md).
- Velocity v_t = (x_t - x_{t-1}) / dt from consecutive posterior samples, v_0 = 0 (walks start at rest).
- Heading turn (4-D latents of PreGrasp4DoF, `heading_turn_rad` > 0): x, y of the latent live in the
  gripper's heading frame, and the camera turns with the gripper about the grip site. A yaw step of
  psi therefore turns the object's offset by -psi without any xy action, which the per-axis forms
  above cannot express (the xy-only damped 4-D latent follows y poorly). With it,
  x_{t+1}[:2] = R(-psi) (x_t[:2] + dt v_{t+1}[:2]), psi = heading_turn_rad * dt v_{t+1}[3]
  (one latent yaw unit = one full-scale yaw step), the exact kinematics of the eye-in-hand camera
  when the latent origin is the pre-grasp pose, which the x_0 prior already pins there.

The ELBO per transition t -> t+1 (u_t = actions[t], the action applied after I_t):
    E_{x~_{t+1} ~ p(x_{t+1} | x_t, u_t; v_t)}[log p(I_{t+1} | x~_{t+1}, C)]
        - KL(q(x_{t+1} | I_{t+1}, C) || p(x_{t+1} | x_t, u_t; v_t)).
Optionally (`initial_prior_std` > 0) the sequence ELBO also has the initial-state term
-KL(q(x_0 | I_0, C) || N(0, initial_prior_std^2)). Eq. (4) alone is unchanged by shifting one
condition's latents by a constant (the transition has A = 0), so each object's latent origin
drifts freely and a pooled correlation over objects suffers. Every walk starts in the same
target view, so a shared prior on x_0 is true to the data and fixes that origin for all objects.
A 4-DoF walk may start away from the target view (`CollectionConfig.walk_start_yaw_deg`,
`walk_start_height_m`): the gripper turns and rises from it by a move it measures itself, and the
prior's mean is that move in latent units (`elbo_terms(starts=...)`), so the origin stays the
target view.
On the simulated data the prior lifts the damped CNVAE's pooled held-out correlation to about
what each object's alone already was, and centring each object on its goal latent does the same:
the gap was the origins. The default std 0.3 did best of those tried (docs/history.md).
The transition only reads posterior samples, never its own predictions, so all time steps are
computed in one batched pass: no Python loop over t.

Latent overshooting (`overshooting` = K > 1, after PlaNet's multi-step prior): the loss also holds
each frame's posterior to the transition rolled open loop from the posterior sample k = 2..K frames
before, KL(q(x_t | I_t, C) || N(roll_k(x_{t-k}, u_{t-k..t-1}), sigma_tr^2)), averaged over k and
weighted like the one-step KL; the posterior side is not detached, so the encoder is what it
shapes. Why: the one-step terms compare consecutive frames, and an encoder that reads a coordinate
with per-frame noise e pays (s - 1)^2 |u|^2 + 2 s^2 var(e) at latent scale s, least at
s = |u|^2 / (|u|^2 + 2 var(e)) < 1. A coordinate that moves little per step next to its reading
noise (the 4-D walks' height) is shrunk, each object by its own factor; the k-step terms pay
(s - 1)^2 |k steps|^2 and prefer s = 1 (tests/test_model.py; measured in docs/fourdof.md). The
k-step std is sigma_tr at every distance, not sqrt(k) sigma_tr as for a random walk: with the
achieved moves and the fixed form the rollout is the exact kinematics, and what sigma_tr covers is
the reading noise of two frames, which does not add up over steps (with sqrt(k) the long distances
pull on s about as weakly as one step does). With commanded actions, whose slack does add up, the
long distances weigh more than a random-walk model of it would give them. Each
start advances one step per iteration, so K - 1 small transition calls serve every distance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from cnvae_suite.errors import CnvaeError

TRANSITIONS = ("fixed", "damped", "learned", "acceleration")
ENCODER_CHANNELS = (32, 64, 128, 256)


def preprocess_images(images_uint8: torch.Tensor, dequantise: bool, generator: torch.Generator | None = None) -> torch.Tensor:
    """(..., H, W, 3) uint8 -> (..., 3, H, W) float in [-0.5, 0.5], plus U(0, 1/256) noise if `dequantise`.

    Without noise the pixel value sits at the centre of its bin so both variants share a mean.
    In place on one new float copy: the same values and strides as ``(images + noise) / 256 - 0.5``
    (tests/test_model.py), in less time per training batch.
    """
    images = images_uint8.movedim(-1, -3).to(torch.float32, copy=True)
    if dequantise:
        images.add_(torch.rand(images.shape, generator=generator, dtype=images.dtype))
    else:
        images.add_(0.5)
    return images.div_(256.0).sub_(0.5)


def images_to_uint8(images: torch.Tensor) -> torch.Tensor:
    """(..., 3, H, W) float in [-0.5, 0.5] -> (..., H, W, 3) uint8."""
    return ((images.float() + 0.5) * 256.0).floor().clamp(0, 255).to(torch.uint8).movedim(-3, -1)


def gaussian_kl(mean_q: torch.Tensor, std_q: torch.Tensor, mean_p: torch.Tensor, std_p: torch.Tensor) -> torch.Tensor:
    """KL(N(mean_q, std_q^2) || N(mean_p, std_p^2)) summed over the last axis (nats, >= 0)."""
    var_ratio = (std_q / std_p) ** 2
    mahalanobis = ((mean_q - mean_p) / std_p) ** 2
    return 0.5 * (var_ratio + mahalanobis - 1.0 - torch.log(var_ratio)).sum(-1)


def with_condition_planes(images: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) images and (B, K) conditions -> (B, 3 + K, H, W): one constant plane per condition entry."""
    planes = condition.to(images.dtype)[:, :, None, None].expand(-1, -1, *images.shape[-2:])
    return torch.cat([images, planes], dim=1)


class Encoder(nn.Module):
    """q(x_t | I_t, C): conv features, concatenated with C, to a diagonal Gaussian.

    `condition_planes` also gives the first conv C as constant input planes (with no padding, a
    per-object shift of its channels), so every conv reads the image knowing the object: with C at
    the heads alone, one set of conv features must serve every object's z, and the power drill's
    height went unread (docs/fourdof.md)."""

    def __init__(self, image_size: tuple[int, int], latent_size: int, condition_size: int, min_std: float,
                 condition_planes: bool = False):
        super().__init__()
        if condition_planes and condition_size == 0:
            raise CnvaeError("condition_planes feeds the condition to the convs: it needs condition_size > 0 (a CNVAE)")
        self.condition_planes = bool(condition_planes)
        layers: list[nn.Module] = []
        in_channels = 3 + (condition_size if condition_planes else 0)
        for channels in ENCODER_CHANNELS:
            layers += [nn.Conv2d(in_channels, channels, kernel_size=4, stride=2), nn.ReLU()]
            in_channels = channels
        self.features = nn.Sequential(*layers, nn.Flatten())
        height, width = image_size
        for _ in ENCODER_CHANNELS:
            height, width = (height - 4) // 2 + 1, (width - 4) // 2 + 1
        if height < 1 or width < 1:
            raise CnvaeError(f"image size {image_size[0]}x{image_size[1]} is too small for the encoder: it needs at least 46 pixels per side")
        features = ENCODER_CHANNELS[-1] * height * width
        self.mean = nn.Linear(features + condition_size, latent_size)
        self.raw_std = nn.Linear(features + condition_size, latent_size)
        self.min_std = min_std

    def forward(self, images: torch.Tensor, condition: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        condition = condition.to(images.dtype)
        pixels = (with_condition_planes(images, condition).contiguous(memory_format=torch.channels_last)
                  if self.condition_planes else images)
        h = torch.cat([self.features(pixels), condition], dim=-1)
        return self.mean(h), F.softplus(self.raw_std(h)) + self.min_std


class BroadcastDecoder(nn.Module):
    """p(I | x, C): spatial broadcast at (H/s, W/s), two 3x3 convs, log2(s) transposed convs up to (H, W)."""

    def __init__(self, image_size: tuple[int, int], latent_size: int, condition_size: int, channels: int, downsample: int):
        super().__init__()
        if downsample < 1 or downsample & (downsample - 1):
            raise CnvaeError(f"decoder_downsample must be a power of two (1, 2, 4, 8, 16), got {downsample}")
        height, width = image_size
        if height % downsample or width % downsample:
            raise CnvaeError(f"image size {height}x{width} is not divisible by decoder_downsample {downsample}")
        self.grid_size = (height // downsample, width // downsample)
        rows = torch.linspace(-1.0, 1.0, self.grid_size[0])
        cols = torch.linspace(-1.0, 1.0, self.grid_size[1])
        self.register_buffer("coords", torch.stack(torch.meshgrid(rows, cols, indexing="ij"))[None], persistent=False)
        self.conv1 = nn.Conv2d(latent_size + condition_size + 2, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        ups: list[nn.Module] = []
        in_channels = channels
        n_up = int(math.log2(downsample))
        for i in range(n_up):
            out_channels = 3 if i == n_up - 1 else max(in_channels // 2, 16)
            ups.append(nn.ConvTranspose2d(in_channels, out_channels, kernel_size=4, stride=2, padding=1))
            in_channels = out_channels
        self.ups = nn.ModuleList(ups)
        self.out = nn.Conv2d(channels, 3, 3, padding=1) if n_up == 0 else None

    def forward(self, latents: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        z = torch.cat([latents, condition.to(latents.dtype)], dim=-1)
        n = z.shape[0]
        h = torch.cat([
            z[:, :, None, None].expand(n, z.shape[1], *self.grid_size),
            self.coords.to(z.dtype).expand(n, 2, *self.grid_size),
        ], dim=1)
        h = F.leaky_relu(self.conv1(h))
        h = F.leaky_relu(self.conv2(h))
        if self.out is not None:
            h = self.out(h)
        for i, up in enumerate(self.ups):
            h = up(h)
            if i < len(self.ups) - 1:
                h = F.leaky_relu(h)
        return torch.tanh(h) / 2.0


class NewtonianTransition(nn.Module):
    """p(x_{t+1} | x_t, u_t; v_t) = N(x_t + dt v_{t+1}, sigma_tr^2); see the module docstring."""

    def __init__(self, form: str, latent_size: int, action_size: int, dt: float, hidden: int, std_init: float,
                 heading_turn_rad: float = 0.0):
        super().__init__()
        if heading_turn_rad < 0 or (heading_turn_rad > 0 and latent_size != 4):
            raise CnvaeError(f"heading_turn_rad={heading_turn_rad} needs a 4-D latent (x, y, z, yaw), got latent_size "
                             f"{latent_size}; allowed: 0 (off) or > 0 with latent_size 4")
        self.heading_turn_rad = float(heading_turn_rad)
        if form not in TRANSITIONS:
            raise CnvaeError(f"transition must be one of {', '.join(TRANSITIONS)}, got {form!r}")
        if form != "learned" and action_size != latent_size:
            raise CnvaeError(
                f"the {form} transition maps each action axis to a latent axis: latent_size must equal the "
                f"action size {action_size}, got {latent_size}; use transition='learned' for other sizes"
            )
        if dt <= 0:
            raise CnvaeError(f"dt must be positive, got {dt}")
        self.form, self.dt = form, float(dt)
        self.log_std = nn.Parameter(torch.full((latent_size,), math.log(std_init)))
        if form == "learned":
            self.f = nn.Sequential(
                nn.Linear(2 * latent_size + action_size, hidden), nn.ReLU(),
                nn.Linear(hidden, hidden), nn.ReLU(),
                nn.Linear(hidden, 3 * latent_size),
            )
            # Start at A = 0, B = -1, C_u = 1: a well-posed damped system rather than a random one.
            nn.init.zeros_(self.f[-1].weight)
            nn.init.zeros_(self.f[-1].bias)
            self.action_in = nn.Linear(action_size, latent_size, bias=False) if action_size != latent_size else None
        elif form == "damped":
            # persistence 1 + dt B = sigmoid(logit) in (0, 1), one per axis; starts at 0.5
            self.persistence_logit = nn.Parameter(torch.zeros(latent_size))

    @property
    def persistence(self) -> torch.Tensor:
        """Velocity kept from one step to the next, 1 + dt B, of the damped form (per axis)."""
        return torch.sigmoid(self.persistence_logit)

    def forward(self, x_t: torch.Tensor, v_t: torch.Tensor, u_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std of x_{t+1}, any leading batch shape."""
        if self.form == "fixed":
            v_next = u_t  # v_t + dt (-v_t / dt + u_t / dt)
        elif self.form == "acceleration":
            v_next = v_t + self.dt * u_t  # A = B = 0, C_u = I
        elif self.form == "damped":
            v_next = self.persistence * v_t + u_t  # v_t + dt (B v_t + u_t / dt)
        else:
            a, log_neg_b, log_c = self.f(torch.cat([x_t, v_t, u_t], dim=-1)).chunk(3, dim=-1)
            force = u_t if self.action_in is None else self.action_in(u_t)
            v_next = v_t + self.dt * (a * x_t - torch.exp(log_neg_b) * v_t + torch.exp(log_c) * force)
        mean = x_t + self.dt * v_next
        if self.heading_turn_rad:
            mean = turn_heading(mean, -self.heading_turn_rad * self.dt * v_next[..., 3])
        return mean, self.log_std.exp().expand_as(mean)


def turn_heading(x: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """`x` (..., L >= 2) with its first two axes turned by `angle` (rad, shape x.shape[:-1])."""
    cos, sin = torch.cos(angle), torch.sin(angle)
    turned = torch.stack([cos * x[..., 0] - sin * x[..., 1], sin * x[..., 0] + cos * x[..., 1]], dim=-1)
    return torch.cat([turned, x[..., 2:]], dim=-1)


@dataclass
class ElboTerms:
    """Per-transition terms of the negative ELBO, each (B, T-1), in nats."""

    recon_nll: torch.Tensor  # -log p(I_{t+1} | x~_{t+1}, C), >= the constant D/2 log(2 pi)
    kl: torch.Tensor  # KL(q(x_{t+1} | I_{t+1}, C) || p(x_{t+1} | x_t, u_t; v_t)), >= 0
    initial_kl: torch.Tensor  # (B,) KL(q(x_0 | I_0, C) || N(0, initial_prior_std^2)); zeros when off
    posterior_mean: torch.Tensor  # (B, T, latent) encoder means, for logging
    overshoot_kl: torch.Tensor | None = None  # (B,) mean over distances 2..K of the k-step KL per frame; None when off
    anchor_kl: torch.Tensor | None = None  # (B,) mean over frames 1..T-1 of the KL to the rollout from the x_0 prior; None when off

    def loss(self, kl_weight: float = 1.0) -> torch.Tensor:
        """Mean negative (KL-weighted) sequence ELBO per transition (plus the overshooting and anchor terms when on)."""
        transitions = self.kl.shape[1]
        loss = (self.recon_nll + kl_weight * self.kl).mean() + kl_weight * self.initial_kl.mean() / transitions
        for extra in (self.overshoot_kl, self.anchor_kl):
            if extra is not None:
                loss = loss + kl_weight * extra.mean()
        return loss


class NewtonianVAE(nn.Module):
    """(Conditional) NewtonianVAE; `condition_size = 0` is the plain NewtonianVAE."""

    def __init__(
        self,
        image_size: tuple[int, int] = (64, 64),
        latent_size: int = 2,
        condition_size: int = 0,
        action_size: int = 2,
        transition: str = "damped",
        dt: float = 1.0,
        decoder_channels: int = 64,
        decoder_downsample: int = 4,
        transition_hidden: int = 32,
        transition_std_init: float = 0.1,
        min_std: float = 1e-3,
        initial_prior_std: float = 0.3,
        heading_turn_rad: float = 0.0,
        overshooting: int = 0,
        anchor_to_start: bool = False,
        condition_planes: bool = False,
    ):
        super().__init__()
        if anchor_to_start and initial_prior_std <= 0:
            raise CnvaeError("anchor_to_start rolls the transition from the x_0 prior: initial_prior_std must be > 0, "
                             f"got {initial_prior_std}")
        self.anchor_to_start = bool(anchor_to_start)
        if overshooting < 0:
            raise CnvaeError(f"overshooting must be >= 0 (0 or 1 = off), got {overshooting}")
        self.overshooting = int(overshooting)
        if latent_size < 1:
            raise CnvaeError(f"latent_size must be at least 1, got {latent_size}")
        if condition_size < 0:
            raise CnvaeError(f"condition_size must be 0 (NewtonianVAE) or more, got {condition_size}")
        if initial_prior_std < 0:
            raise CnvaeError(f"initial_prior_std must be >= 0 (0 = no prior on x_0), got {initial_prior_std}")
        self.initial_prior_std = float(initial_prior_std)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.latent_size, self.condition_size, self.action_size = latent_size, condition_size, action_size
        self.encoder = Encoder(self.image_size, latent_size, condition_size, min_std, condition_planes)
        self.decoder = BroadcastDecoder(self.image_size, latent_size, condition_size, decoder_channels, decoder_downsample)
        self.transition = NewtonianTransition(transition, latent_size, action_size, dt, transition_hidden, transition_std_init,
                                              heading_turn_rad)

    # -- inputs --------------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        """Where the weights live; inputs are moved here (a no-op on the CPU), outputs stay here."""
        return next(self.parameters()).device

    def check_condition(self, condition: torch.Tensor, batch: int) -> torch.Tensor:
        """`condition` as a (batch, condition_size) tensor on the model's device; CnvaeError if its size is wrong."""
        if condition.ndim != 2 or condition.shape[1] != self.condition_size:
            raise CnvaeError(
                f"condition has shape {tuple(condition.shape)} but this model takes ({batch}, {self.condition_size}) "
                f"(condition size {self.condition_size}{', i.e. no condition' if self.condition_size == 0 else ''})"
            )
        if condition.shape[0] != batch:
            raise CnvaeError(f"condition has {condition.shape[0]} rows for {batch} inputs")
        return condition.to(self.device)

    def _check_images(self, images: torch.Tensor) -> None:
        if tuple(images.shape[-3:]) != (3, *self.image_size):
            raise CnvaeError(
                f"images have shape {tuple(images.shape)}; this model takes (..., 3, {self.image_size[0]}, {self.image_size[1]})"
            )

    # -- the three distributions ---------------------------------------------------------------
    def encode(self, images: torch.Tensor, condition: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q(x | I, C): mean and std (N, latent) of float images (N, 3, H, W) in [-0.5, 0.5]."""
        self._check_images(images)
        return self.encoder(images.to(self.device), self.check_condition(condition, images.shape[0]))

    def decode(self, latents: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """Mean of p(I | x, C): (N, 3, H, W) in [-0.5, 0.5]."""
        if latents.ndim != 2 or latents.shape[1] != self.latent_size:
            raise CnvaeError(f"latents have shape {tuple(latents.shape)}; this model takes (N, {self.latent_size})")
        return self.decoder(latents.to(self.device), self.check_condition(condition, latents.shape[0]))

    def elbo_terms(self, images: torch.Tensor, actions: torch.Tensor, condition: torch.Tensor,
                   targets: torch.Tensor | None = None, starts: torch.Tensor | None = None) -> ElboTerms:
        """Negative-ELBO terms of sequences: images (B, T, 3, H, W) float, actions (B, T, A), condition (B, C).

        Transition t -> t+1 uses actions[:, t] (applied after I_t, leading to I_{t+1}). `targets` (the
        images' shape) are what the decoder must reconstruct instead of `images`: the clean frames of
        augmented inputs, so the latent cannot carry the augmentation. `starts` (B, latent) is where
        each walk's first frame is from the target view in latent units (the gripper's own measured
        offset, `SequenceDataset.start_states`): the mean of the x_0 prior and the anchor's origin
        (None: every walk starts at the target view, the latent origin).
        """
        batch, steps = images.shape[:2]
        self._check_images(images)
        if steps < 2 or actions.shape != (batch, steps, self.action_size):
            raise CnvaeError(f"need actions of shape ({batch}, {steps}, {self.action_size}) and T >= 2, got {tuple(actions.shape)}")
        condition = self.check_condition(condition, batch)
        if starts is not None and starts.shape != (batch, self.latent_size):
            raise CnvaeError(f"need starts of shape ({batch}, {self.latent_size}), got {tuple(starts.shape)}")
        frame_condition = condition[:, None].expand(batch, steps, self.condition_size).reshape(batch * steps, -1)
        mean_q, std_q = self.encoder(images.reshape(batch * steps, *images.shape[2:]), frame_condition)
        mean_q = mean_q.float().reshape(batch, steps, -1)
        std_q = std_q.float().reshape(batch, steps, -1)
        x = mean_q + std_q * torch.randn_like(mean_q)  # reparameterised posterior samples
        dt = self.transition.dt
        v = torch.cat([torch.zeros_like(x[:, :1]), (x[:, 1:] - x[:, :-1]) / dt], dim=1)
        mean_p, std_p = self.transition(x[:, :-1], v[:, :-1], actions[:, :-1].float())
        x_transition = mean_p + std_p * torch.randn_like(mean_p)  # the decoder sees the transition sample
        next_condition = condition[:, None].expand(batch, steps - 1, self.condition_size).reshape(batch * (steps - 1), -1)
        recon = self.decoder(x_transition.reshape(batch * (steps - 1), -1), next_condition).float()
        target = (images if targets is None else targets)[:, 1:].reshape(recon.shape).float()
        pixels = recon[0].numel()
        recon_nll = 0.5 * (recon - target).pow(2).flatten(1).sum(1) + 0.5 * pixels * math.log(2 * math.pi)
        kl = gaussian_kl(mean_q[:, 1:], std_q[:, 1:], mean_p, std_p)
        if self.initial_prior_std > 0:
            prior_mean = torch.zeros_like(mean_q[:, 0]) if starts is None else starts.float()
            initial_kl = gaussian_kl(mean_q[:, 0], std_q[:, 0], prior_mean, torch.full_like(prior_mean, self.initial_prior_std))
        else:
            initial_kl = torch.zeros(batch, device=mean_q.device)
        overshoot_kl = self._overshoot_kl(x, v, actions.float(), mean_q, std_q, std_p) if self.overshooting > 1 else None
        anchor_kl = self._anchor_kl(actions.float(), mean_q, std_q, std_p, starts) if self.anchor_to_start else None
        return ElboTerms(recon_nll=recon_nll.reshape(batch, steps - 1), kl=kl, initial_kl=initial_kl, posterior_mean=mean_q,
                         overshoot_kl=overshoot_kl, anchor_kl=anchor_kl)

    def _open_loop_step(self, state: torch.Tensor, velocity: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of the transition's mean from a predicted state: (next state, its velocity), the
        velocity taken from consecutive states as `elbo_terms` takes it from consecutive samples."""
        mean, _ = self.transition(state, velocity, u)
        return mean, (mean - state) / self.transition.dt

    def _anchor_kl(self, actions: torch.Tensor, mean_q: torch.Tensor, std_q: torch.Tensor, std_p: torch.Tensor,
                   starts: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) the mean over t = 1..T-1 of KL(q(x_t | I_t, C) || N(roll_t(x_s, u_0..t-1), s_0^2 + sigma_tr^2)).

        Every walk starts in the target view, or at its known offset `starts` from it (x_s; zero when
        None), where the x_0 prior N(x_s, s_0^2) puts the latent; rolled through the walk's moves it
        says where each later frame's latent is. The one-step and overshooting terms compare frames
        with each other and leave a per-object offset to the one x_0 term a sequence has; this holds
        every frame to the shared origin.
        """
        steps = mean_q.shape[1]
        state = torch.zeros_like(mean_q[:, :1]) if starts is None else starts.float()[:, None]
        velocity = torch.zeros_like(state)
        rolled = []
        for t in range(1, steps):
            state, velocity = self._open_loop_step(state, velocity, actions[:, t - 1:t])
            rolled.append(state)
        std = torch.sqrt(std_p ** 2 + self.initial_prior_std ** 2)
        return gaussian_kl(mean_q[:, 1:], std_q[:, 1:], torch.cat(rolled, dim=1), std).mean(dim=1)

    def _overshoot_kl(self, x: torch.Tensor, v: torch.Tensor, actions: torch.Tensor, mean_q: torch.Tensor,
                      std_q: torch.Tensor, std_p: torch.Tensor) -> torch.Tensor:
        """(B,) latent overshooting: the mean over k = 2..K of KL(q(x_t | I_t, C) || p_k(x_t | x_{t-k}, u_{t-k..t-1})).

        p_k rolls the transition's mean k steps open loop from the posterior sample x_{t-k} (velocity
        from consecutive predictions, as the one-step term takes it from consecutive samples) with
        the one-step std sigma_tr at every distance (why: the module docstring). Every start
        advances one step per iteration, so K - 1 batched transition calls serve all distances.
        """
        steps = x.shape[1]
        horizon = min(self.overshooting, steps - 1)
        state, velocity = x[:, :-1], v[:, :-1]
        terms = []
        for k in range(1, horizon + 1):
            starts = steps - k  # starts 0..steps-k-1 still have a frame k steps on
            state, velocity = self._open_loop_step(state[:, :starts], velocity[:, :starts], actions[:, k - 1:k - 1 + starts])
            if k >= 2:
                terms.append(gaussian_kl(mean_q[:, k:], std_q[:, k:], state, std_p[:, :starts]).mean(dim=1))
        if not terms:
            return torch.zeros(x.shape[0], device=x.device)
        return torch.stack(terms, dim=1).mean(dim=1)
