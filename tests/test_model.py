"""The (Conditional) NewtonianVAE's distributions and ELBO terms (Eq. 1-4)."""
from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model import config as training
from cnvae_suite.world_model.model import (
    TRANSITIONS,
    NewtonianTransition,
    NewtonianVAE,
    gaussian_kl,
    images_to_uint8,
    preprocess_images,
)


def _batch(batch=3, steps=5, condition_size=2, seed=0):
    generator = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (batch, steps, 64, 64, 3), dtype=torch.uint8, generator=generator)
    actions = torch.rand(batch, steps, 2, generator=generator) * 2 - 1
    condition = torch.zeros(batch, condition_size)
    if condition_size:
        condition[torch.arange(batch), torch.arange(batch) % condition_size] = 1
    return preprocess_images(images, dequantise=True), actions, condition


@pytest.mark.parametrize("condition_size", [0, 3])
@pytest.mark.parametrize("transition", TRANSITIONS)
def test_elbo_terms_have_per_transition_shapes_and_signs(condition_size, transition):
    torch.manual_seed(0)
    model = NewtonianVAE(condition_size=condition_size, transition=transition)
    images, actions, condition = _batch(condition_size=condition_size)
    terms = model.elbo_terms(images, actions, condition)
    assert terms.recon_nll.shape == (3, 4) and terms.kl.shape == (3, 4)
    assert terms.posterior_mean.shape == (3, 5, 2)
    assert torch.all(terms.kl >= 0) and terms.initial_kl.shape == (3,) and torch.all(terms.initial_kl >= 0)
    # Gaussian NLL with sigma_I = 1 is at least its normalising constant D/2 log(2 pi)
    assert torch.all(terms.recon_nll >= 0.5 * 64 * 64 * 3 * math.log(2 * math.pi))
    loss = terms.loss()
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    for name in ("encoder.mean.weight", "encoder.raw_std.weight", "decoder.conv1.weight", "transition.log_std"):
        grad = dict(model.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0, f"no gradient reaches {name}"


def test_gaussian_kl_matches_torch_distributions():
    torch.manual_seed(1)
    mq, mp = torch.randn(7, 2), torch.randn(7, 2)
    sq, sp = torch.rand(7, 2) + 0.1, torch.rand(7, 2) + 0.1
    expected = torch.distributions.kl_divergence(torch.distributions.Normal(mq, sq), torch.distributions.Normal(mp, sp)).sum(-1)
    torch.testing.assert_close(gaussian_kl(mq, sq, mp, sp), expected)
    assert torch.allclose(gaussian_kl(mq, sq, mq, sq), torch.zeros(7), atol=1e-6)


def test_fixed_transition_moves_the_latent_by_dt_times_the_action_whatever_the_velocity():
    transition = NewtonianTransition("fixed", latent_size=2, action_size=2, dt=0.5, hidden=8, std_init=0.1)
    x, u = torch.tensor([[1.0, -2.0]]), torch.tensor([[0.4, 1.0]])
    for v in (torch.zeros(1, 2), torch.tensor([[30.0, -7.0]])):
        mean, std = transition(x, v, u)
        torch.testing.assert_close(mean, x + 0.5 * u)
    torch.testing.assert_close(std, torch.full((1, 2), 0.1))


def test_damped_transition_keeps_a_learned_share_of_the_velocity():
    transition = NewtonianTransition("damped", latent_size=2, action_size=2, dt=0.5, hidden=8, std_init=0.1)
    x, v, u = torch.tensor([[1.0, -2.0]]), torch.tensor([[0.2, -0.4]]), torch.tensor([[0.4, 1.0]])
    torch.testing.assert_close(transition.persistence, torch.full((2,), 0.5))
    mean, _ = transition(x, v, u)
    torch.testing.assert_close(mean, x + 0.5 * (0.5 * v + u))
    assert transition.persistence_logit.requires_grad


def test_learned_transition_starts_as_a_damped_system():
    transition = NewtonianTransition("learned", latent_size=2, action_size=2, dt=0.5, hidden=8, std_init=0.1)
    x, v, u = torch.tensor([[1.0, -2.0]]), torch.tensor([[0.2, 0.2]]), torch.tensor([[0.4, 1.0]])
    mean, _ = transition(x, v, u)
    v_next = v + 0.5 * (0 * x - 1 * v + 1 * u)  # A = 0, B = -1, C_u = 1
    torch.testing.assert_close(mean, x + 0.5 * v_next)


class _PositionEncoder(nn.Module):
    """Encodes an image as the latent stored in its first two pixels (a test double)."""

    def forward(self, images, condition):
        return images[:, :2, 0, 0].float(), torch.full((len(images), 2), 1e-2)


def test_action_t_drives_the_transition_from_frame_t_to_t_plus_1():
    """The pitfall in the reference code: actions used one step early. Here the KL is small only
    when the latent path follows x_{t+1} = x_t + dt * actions[t]."""
    torch.manual_seed(0)
    model = NewtonianVAE(dt=0.5, transition="fixed", transition_std_init=0.05)
    model.encoder = _PositionEncoder()
    steps = 6
    actions = torch.rand(1, steps, 2) * 2 - 1
    path = torch.zeros(1, steps, 2)
    for t in range(steps - 1):
        path[:, t + 1] = path[:, t] + 0.5 * actions[:, t]
    images = torch.zeros(1, steps, 3, 64, 64)
    images[:, :, :2, 0, 0] = path
    aligned = model.elbo_terms(images, actions, torch.zeros(1, 0)).kl.mean()
    shifted = torch.cat([torch.zeros(1, 1, 2), actions[:, :-1]], dim=1)  # actions one step late
    misaligned = model.elbo_terms(images, shifted, torch.zeros(1, 0)).kl.mean()
    # aligned: only the std mismatch (about 1.1 nats per axis); misaligned: tens of nats
    assert aligned < 3.0 and misaligned > 10 * aligned


def test_initial_state_prior_pins_the_latent_origin_that_eq4_leaves_free():
    """Shifting every latent of a sequence by a constant leaves Eq. (4)'s terms unchanged; only
    the prior on x_0 (all walks start in the target view) tells the shifted path apart."""
    torch.manual_seed(0)
    model = NewtonianVAE(dt=1.0, transition_std_init=0.05, initial_prior_std=0.5)
    model.encoder = _PositionEncoder()
    steps = 5
    actions = torch.rand(1, steps, 2) * 2 - 1
    path = torch.cat([torch.zeros(1, 1, 2), actions[:, :-1].cumsum(1)], dim=1)
    terms = {}
    for shift in (0.0, 3.0):
        images = torch.zeros(1, steps, 3, 64, 64)
        images[:, :, :2, 0, 0] = path + shift
        torch.manual_seed(1)
        terms[shift] = model.elbo_terms(images, actions, torch.zeros(1, 0))
    torch.testing.assert_close(terms[0.0].kl, terms[3.0].kl)
    assert terms[0.0].initial_kl.shape == (1,)
    assert terms[3.0].initial_kl.item() > terms[0.0].initial_kl.item() + 10
    model.initial_prior_std = 0.0
    assert model.elbo_terms(images, actions, torch.zeros(1, 0)).initial_kl.eq(0).all()


def _read_path(model, path, actions, seed=1, starts=None):
    """ELBO terms of a model whose encoder reads `path` (1, T, 2) back from the images."""
    images = torch.zeros(1, path.shape[1], 3, 64, 64)
    images[:, :, :2, 0, 0] = path
    torch.manual_seed(seed)
    return model.elbo_terms(images, actions, torch.zeros(1, 0), starts=starts)


def test_overshooting_holds_a_noisy_reading_to_the_physical_scale_that_one_step_terms_shrink():
    """Why the 4-D latent's z came out at half scale, and the lever: with per-frame reading noise
    e, Eq. (4)'s one-step KL is lower for a latent shrunk to s = 0.5 of the path (it pays
    (s-1)^2 |step|^2 + 2 s^2 var(e)) than for the true path; the k-step terms pay (s-1)^2 |k steps|^2
    and prefer the true scale."""
    model = NewtonianVAE(transition="fixed", transition_std_init=0.1, initial_prior_std=0.0, overshooting=14)
    model.encoder = _PositionEncoder()
    steps = 15
    generator = torch.Generator().manual_seed(0)
    actions = 0.3 + 0.05 * torch.randn(1, steps, 2, generator=generator)  # a persistent walk, 0.3 a step
    path = torch.cat([torch.zeros(1, 1, 2), actions[:, :-1].cumsum(1)], dim=1)
    noise = 0.3 * torch.randn(1, steps, 2, generator=generator)
    true, shrunk = (_read_path(model, scale * (path + noise), actions) for scale in (1.0, 0.5))
    assert shrunk.kl.mean() < true.kl.mean()  # the one-step terms prefer the shrunk latent
    assert true.overshoot_kl.item() < 0.5 * shrunk.overshoot_kl.item()  # the k-step terms do not
    kl_terms = {name: terms.kl.mean() + terms.overshoot_kl.mean() for name, terms in (("true", true), ("shrunk", shrunk))}
    assert kl_terms["true"] < kl_terms["shrunk"]  # together: the true scale (the decoder is untrained here)


def test_overshooting_rolls_the_transition_open_loop_and_is_off_by_default():
    """A latent that follows the fixed transition exactly pays, at distance k, only the std
    mismatch KL(N(m, s^2) || N(m, sigma^2)), as one step does; K = 2 averages that single distance."""
    steps = 6
    actions = torch.rand(1, steps, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    path = torch.cat([torch.zeros(1, 1, 2), actions[:, :-1].cumsum(1)], dim=1)
    model = NewtonianVAE(transition="fixed", transition_std_init=0.05, initial_prior_std=0.0)
    model.encoder = _PositionEncoder()
    off = _read_path(model, path, actions)
    assert off.overshoot_kl is None
    model.overshooting = 2
    on = _read_path(model, path, actions)
    torch.testing.assert_close(on.kl, off.kl)  # the one-step terms are unchanged
    ratio = 1e-2 / 0.05
    # each frame's posterior mean sits 1e-2 (its std) from the sample the rollout started at: the
    # mahalanobis part is about two stds squared over 2 sigma^2, small next to the std mismatch
    std_mismatch = 2 * 0.5 * (ratio ** 2 - 1 - 2 * math.log(ratio))
    assert on.overshoot_kl.item() == pytest.approx(std_mismatch, rel=0.05)
    assert on.loss() > off.loss()
    with pytest.raises(CnvaeError, match="overshooting must be >= 0"):
        NewtonianVAE(overshooting=-1)


def test_anchor_to_start_holds_every_frame_to_the_shared_origin_that_frame_to_frame_terms_leave_free():
    """A whole walk shifted by a constant pays the same one-step and overshooting terms; the x_0
    prior tells it apart on one frame, the anchor on every frame (here the other 5)."""
    steps = 6
    actions = torch.rand(1, steps, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    path = torch.cat([torch.zeros(1, 1, 2), actions[:, :-1].cumsum(1)], dim=1)
    model = NewtonianVAE(transition="fixed", transition_std_init=0.05, initial_prior_std=0.3, overshooting=5,
                         anchor_to_start=True)
    model.encoder = _PositionEncoder()
    on_path, shifted = (_read_path(model, path + shift, actions) for shift in (0.0, 1.0))
    torch.testing.assert_close(on_path.kl, shifted.kl)
    torch.testing.assert_close(on_path.overshoot_kl, shifted.overshoot_kl)
    # per frame the shift costs 1 / (2 (0.3^2 + 0.05^2)) per axis: about 10.8 nats for the two axes
    extra = shifted.anchor_kl - on_path.anchor_kl
    assert extra.item() == pytest.approx(2 * 0.5 / (0.3 ** 2 + 0.05 ** 2), rel=0.02)
    assert extra.item() > 4 * (shifted.initial_kl - on_path.initial_kl).item() / (steps - 1)
    # a walk that starts at a known offset from the target view: the prior and the anchor start there
    offset = torch.tensor([[1.0, -0.5]])
    started = _read_path(model, path + offset[:, None], actions, starts=offset)
    torch.testing.assert_close(started.initial_kl, on_path.initial_kl)
    torch.testing.assert_close(started.anchor_kl, on_path.anchor_kl)
    assert _read_path(model, path, actions, starts=offset).anchor_kl.item() > on_path.anchor_kl.item() + 4
    with pytest.raises(CnvaeError, match=r"need starts of shape \(1, 2\)"):
        _read_path(model, path, actions, starts=torch.zeros(1, 4))
    model.anchor_to_start = False
    assert _read_path(model, path, actions).anchor_kl is None
    with pytest.raises(CnvaeError, match="anchor_to_start rolls the transition from the x_0 prior: initial_prior_std must be > 0"):
        NewtonianVAE(initial_prior_std=0.0, anchor_to_start=True)


def test_preprocessing_scales_to_half_unit_range_with_dequantisation_noise():
    images = torch.tensor([0, 255], dtype=torch.uint8).reshape(1, 1, 2, 1).expand(1, 1, 2, 3)
    clean = preprocess_images(images, dequantise=False)
    assert clean.shape == (1, 3, 1, 2)
    noisy = torch.stack([preprocess_images(images, dequantise=True) for _ in range(200)])
    assert noisy.min() >= -0.5 and noisy.max() <= 0.5
    assert (noisy - noisy.mean(0)).abs().max() <= 1 / 256
    torch.testing.assert_close(noisy.mean(0), clean, atol=2e-4, rtol=0)
    assert torch.equal(images_to_uint8(clean), images)



@pytest.mark.parametrize("dequantise", [True, False])
def test_preprocessing_in_place_matches_the_formula_bit_for_bit(dequantise):
    # The in-place version must give the trained checkpoints of (images + noise) / 256 - 0.5:
    # the same values and the same (channels-last) strides, so every conv sees the same input.
    images = torch.randint(0, 256, (2, 3, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(5))
    before = images.clone()
    moved = images.movedim(-1, -3).float()
    noise = torch.rand(moved.shape, generator=torch.Generator().manual_seed(9)) if dequantise else torch.full_like(moved, 0.5)
    expected = (moved + noise) / 256.0 - 0.5
    got = preprocess_images(images, dequantise=dequantise, generator=torch.Generator().manual_seed(9))
    assert got.stride() == expected.stride()
    assert torch.equal(got, expected)
    assert torch.equal(images, before)  # the caller's uint8 batch is untouched

def test_wrong_condition_size_is_a_clear_error():
    model = NewtonianVAE(condition_size=2)
    images, actions, _ = _batch(condition_size=0)
    with pytest.raises(CnvaeError, match="condition size 2"):
        model.elbo_terms(images, actions, torch.zeros(3, 3))
    with pytest.raises(CnvaeError, match="condition size 0"):
        NewtonianVAE(condition_size=0).encode(images[:, 0], torch.zeros(3, 2))


def test_bad_sizes_are_clear_errors():
    with pytest.raises(CnvaeError, match="too small"):
        NewtonianVAE(image_size=(32, 32))
    with pytest.raises(CnvaeError, match="divisible"):
        NewtonianVAE(image_size=(68, 68), decoder_downsample=8)
    with pytest.raises(CnvaeError, match="latent_size must equal"):
        NewtonianVAE(latent_size=3, transition="fixed")
    with pytest.raises(CnvaeError, match="transition must be one of"):
        NewtonianVAE(transition="magic")
    with pytest.raises(CnvaeError, match=r"\(\.\.\., 3, 64, 64\)"):
        NewtonianVAE().encode(torch.zeros(2, 3, 48, 48), torch.zeros(2, 0))


def test_larger_latent_and_other_image_sizes_work_with_the_learned_transition():
    model = NewtonianVAE(image_size=(96, 128), latent_size=4, transition="learned", condition_size=1)
    images = torch.zeros(2, 3, 3, 96, 128)
    terms = model.elbo_terms(images, torch.zeros(2, 3, 2), torch.ones(2, 1))
    assert terms.kl.shape == (2, 2)
    assert model.decode(torch.zeros(5, 4), torch.ones(5, 1)).shape == (5, 3, 96, 128)


def test_reference_decoder_is_the_full_resolution_broadcast():
    """decoder_downsample = 1 is the paper's spatial-broadcast decoder (about 0.05 M parameters)."""
    model = NewtonianVAE(decoder_downsample=1)
    decoder_params = sum(p.numel() for p in model.decoder.parameters())
    encoder_params = sum(p.numel() for p in model.encoder.parameters())
    assert 40_000 < decoder_params < 60_000
    assert 0.65e6 < encoder_params < 0.72e6
    assert model.decode(torch.zeros(2, 2), torch.zeros(2, 0)).shape == (2, 3, 64, 64)


def test_training_module_knows_the_same_transition_forms():
    assert training.TRANSITIONS == TRANSITIONS


def test_heading_turn_turns_the_latent_xy_by_the_steps_yaw_and_leaves_z_and_yaw_alone():
    step_rad = math.radians(15.0)
    transition = NewtonianTransition("fixed", latent_size=4, action_size=4, dt=1.0, hidden=8, std_init=0.1,
                                     heading_turn_rad=step_rad)
    x, v = torch.tensor([[2.0, 0.0, 0.3, -1.0]]), torch.zeros(1, 4)
    mean, _ = transition(x, v, torch.tensor([[0.0, 0.0, 0.0, 2.0]]))  # two full yaw steps: 30 degrees
    torch.testing.assert_close(mean, torch.tensor([[2.0 * math.cos(-2 * step_rad), 2.0 * math.sin(-2 * step_rad), 0.3, 1.0]]))
    # an xy move is taken before the turn: the offset the camera sees after both
    mean, _ = transition(x, v, torch.tensor([[-2.0, 1.0, 0.5, 1.0]]))
    torch.testing.assert_close(mean[0, :2], torch.tensor([math.sin(step_rad), math.cos(step_rad)]))
    torch.testing.assert_close(mean[0, 2:], torch.tensor([0.8, 0.0]))
    plain = NewtonianTransition("fixed", latent_size=4, action_size=4, dt=1.0, hidden=8, std_init=0.1)
    u = torch.tensor([[0.1, -0.2, 0.0, 0.7]])
    torch.testing.assert_close(plain(x, v, u)[0], x + u)  # off: the per-axis form, unchanged


def test_heading_turn_needs_a_4d_latent():
    with pytest.raises(CnvaeError, match="heading_turn_rad=0.2 needs a 4-D latent"):
        NewtonianTransition("damped", latent_size=2, action_size=2, dt=1.0, hidden=8, std_init=0.1, heading_turn_rad=0.2)
    with pytest.raises(CnvaeError, match="heading_turn_rad=0.2 needs latent_size 4"):
        training.TrainConfig(heading_turn_rad=0.2).validate()
    with pytest.raises(CnvaeError, match="heading_turn_rad must be >= 0"):
        training.TrainConfig(latent_size=4, heading_turn_rad=-0.1).validate()


def _zero_condition_at_the_heads(model: NewtonianVAE, features: int) -> None:
    """Zero the heads' weights on the condition entries (after the conv features)."""
    with torch.no_grad():
        for head in (model.encoder.mean, model.encoder.raw_std):
            head.weight[:, features:] = 0


def test_condition_planes_let_the_convs_read_the_object_that_the_heads_alone_see_after_them():
    images, _, condition = _batch(batch=2, steps=1, condition_size=2)
    images = images[:1, 0].expand(2, -1, -1, -1).contiguous()  # one image under two conditions
    readings = {}
    for planes in (False, True):
        torch.manual_seed(0)
        model = NewtonianVAE(latent_size=4, action_size=4, condition_size=2, condition_planes=planes)
        assert model.encoder.features[0].in_channels == (5 if planes else 3)
        _zero_condition_at_the_heads(model, model.encoder.mean.in_features - 2)
        mean, std = model.encode(images, condition)
        readings[planes] = (mean[0] - mean[1]).abs().max().item(), (std[0] - std[1]).abs().max().item()
    assert max(readings[False]) < 1e-6  # the convs cannot tell the objects apart
    assert min(readings[True]) > 1e-4  # with the planes they do, before the heads add the condition
    model = training.build_model(training.TrainConfig(model="cnvae", condition_planes=True), (64, 64), 3)
    channels_last = torch.rand(2, 3, 64, 64).contiguous(memory_format=torch.channels_last)
    assert model.encode(channels_last, torch.eye(3)[:2])[0].shape == (2, 2)


def test_condition_planes_need_a_condition():
    with pytest.raises(CnvaeError, match="condition_planes feeds the condition to the convs: it needs condition_size > 0"):
        NewtonianVAE(condition_size=0, condition_planes=True)
    with pytest.raises(CnvaeError, match="condition_planes feeds the object condition to the encoder: it needs model cnvae, got 'nvae'"):
        training.TrainConfig(model="nvae", condition_planes=True).validate()
    assert training.TrainConfig.from_dict({"model": "cnvae"}).condition_planes is False  # a checkpoint from before the field
