"""The encoder path (pixels and range readings): the renderer's known images, the encoder's
shapes and gradients, its latent's probe on a small budget, bad observations refused, and the
observed tasks' smoke runs."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mixioc
from mixioc.core import encoder as enc
from mixioc.core.batched import fit_stack
from mixioc.core.trees import take
from mixioc.tasks import observations as obs
from mixioc.tasks import pendulum


def test_the_renderer_draws_a_known_angle():
    size = 32
    # theta = 0 now (the rod up); one step ago theta - theta_dot dt = -pi/2 (the rod left).
    state = jnp.array([0.0, math.pi / 2 / pendulum.PENDULUM_DT])
    now, before = np.asarray(obs.render(state, size)).reshape(2, size, size)
    assert now.min() == 0.0 and now.max() == 1.0
    # The rod reaches 0.8 of the half width: 12.8 pixels from the centre (row 16 from the top).
    assert now[4:15, 15:17].min() == 1.0        # above the pivot, on the axis
    assert now[18:, :].max() == 0.0             # nothing below it
    assert now[:, :13].max() == 0.0 and now[:, 19:].max() == 0.0
    assert before[15:17, 4:15].min() == 1.0     # left of the pivot
    assert before[:, 19:].max() == 0.0
    np.testing.assert_allclose(before, np.asarray(obs.render_angles(
        jnp.asarray(-math.pi / 2), size)), atol=1e-6)
    # a quarter turn of the state turns the image a quarter turn
    right = np.asarray(obs.render_angles(jnp.asarray(math.pi / 2), size))
    np.testing.assert_allclose(right, np.rot90(now, k=-1), atol=1e-5)


def test_range_readings_by_hand():
    readings = np.asarray(obs.range_readings(jnp.zeros(2)))
    assert readings.shape == (2 * len(obs.RANGE_SENSORS),)
    # Sensor 0 sits at 1.5 (cos 0.3, sin 0.3) = (1.433, 0.443); the rod (0, 0)-(0, 1) is
    # nearest at (0, 0.443), so the reading is 1.5 cos 0.3 = 1.433 in both frames.
    assert readings[0] == pytest.approx(1.5 * math.cos(0.3), rel=1e-6)
    assert readings[len(obs.RANGE_SENSORS)] == pytest.approx(1.5 * math.cos(0.3), rel=1e-6)
    assert np.all(readings >= 0.5)              # every sensor is half a rod away or more


def _observed_pairs(sensor, n=120, seed=0, fraction=0.0):
    task = obs.ObservedPendulumTask(sensor=sensor)
    expert = pendulum.solve_expert()
    return task, expert, task.demonstrations(expert, fraction, n, seed)


def test_encoder_shapes_and_gradients_through_every_part():
    config = obs.default_encoder("pixels")
    task, _, demos = _observed_pairs("pixels", n=40)
    assert demos.states.shape == (40, config.observation_dim) == (40, 2 * 32 * 32)
    data = enc.encoder_data(demos, config)
    assert data.frames.shape == (40, 2, 32 * 32) and data.next_frames.shape == (40, 32 * 32)
    frames = enc.training_frames(data)
    assert frames.shape == (120, 32 * 32)  # each pair's two frames and its next frame
    networks = enc._networks(jax.random.key(0), config)
    shift, scale, gain = enc._standardiser(np.asarray(frames), config)
    inputs = (enc.frame_inputs(frames, config) - shift) / scale
    assert inputs.shape == (120, 1 + enc.MOMENTS)  # the mean intensity, then the moments
    np.testing.assert_allclose(np.asarray(enc.frame_inputs(frames, config))[:, 0],
                               np.asarray(frames).mean(axis=1), rtol=1e-5)
    thumbnails = dataclasses.replace(config, pool=8, moments=False)
    pooled = np.asarray(enc.pool_frames(frames, thumbnails))
    assert pooled.shape == (120, 4 * 4)
    assert pooled[0, 5] == pytest.approx(float(frames[0].reshape(32, 32)[8:16, 8:16].mean()),
                                         rel=1e-5)  # row 1, column 1 of the 4 x 4 thumbnail

    def reconstruction(nets):
        encoder, decoder = nets
        return jnp.mean((jax.vmap(decoder)(jax.vmap(encoder)(inputs)) - inputs) ** 2)

    def code_penalty(nets):
        return jnp.mean(jax.vmap(nets[0])(inputs) ** 2)

    # the reconstruction reaches every array of the frame encoder and of its decoder, the
    # code penalty every array of the frame encoder
    for term, parts in ((reconstruction, (0, 1)), (code_penalty, (0,))):
        grads = eqx.filter_grad(term)(networks)
        for part in parts:
            for leaf in jax.tree_util.tree_leaves(eqx.filter(grads[part], eqx.is_array)):
                assert np.all(np.isfinite(leaf)) and float(jnp.abs(leaf).max()) > 0

    encoder = enc.Encoder(networks[0], shift, scale, config)
    z = jax.vmap(encoder)(jnp.asarray(demos.states))
    assert z.shape == (40, config.latent_dim) == (40, 6)
    codes = jax.vmap(encoder.codes)(jnp.asarray(demos.states))
    np.testing.assert_allclose(z[:, :3], codes[:, 0], rtol=1e-6)
    np.testing.assert_allclose(z[:, 3:], codes[:, 0] - codes[:, 1], rtol=1e-5, atol=1e-6)


def test_image_moments_by_hand_and_of_the_rod():
    config = dataclasses.replace(obs.default_encoder("pixels"), pool=8)
    assert config.moments and config.input_dim == 4 * 4 + enc.MOMENTS
    # two lit pixels, top-left and the one to its right: the mean between them, a spread
    # along x only
    frame = np.zeros((32, 32), np.float32)
    frame[0, 0] = frame[0, 1] = 1.0
    moments = np.asarray(enc.frame_moments(jnp.asarray(frame.reshape(1, -1)), config))[0]
    pixel = 2.0 / 32
    np.testing.assert_allclose(moments, [-1 + pixel, 1 - pixel / 2, (pixel / 2) ** 2, 0, 0],
                               atol=1e-6)
    # a blank frame's moments are 0, not NaN
    blank = np.asarray(enc.frame_moments(jnp.zeros((1, 32 * 32)), config))
    np.testing.assert_array_equal(blank, np.zeros((1, enc.MOMENTS)))
    # the rod's mean lies along it, at angle theta from up, its length's centre nearly
    theta = jnp.linspace(-3.0, 3.0, 13)
    frames = obs.render_angles(theta, 32).reshape(13, -1)
    mx, my = np.asarray(enc.frame_moments(frames, config))[:, :2].T
    np.testing.assert_allclose(np.arctan2(mx, my), theta, atol=5e-3)
    np.testing.assert_allclose(np.hypot(mx, my), obs.ROD_LENGTH / 2, rtol=0.08)
    # inputs: the pooled pixels, then the moments
    inputs = np.asarray(enc.frame_inputs(frames, config))
    np.testing.assert_array_equal(inputs[:, :16], np.asarray(enc.pool_frames(frames, config)))
    np.testing.assert_array_equal(inputs[:, 16:], np.asarray(enc.frame_moments(frames,
                                                                               config)))
    with pytest.raises(mixioc.MixiocError, match="moments are an image's"):
        dataclasses.replace(obs.default_encoder("range"), moments=True).validate()
    # the moments weigh positions by intensity: standardised (negative) images are refused
    with pytest.raises(mixioc.MixiocError, match="non-negative intensities") as error:
        enc.check_observations(np.full((2, config.observation_dim), -0.5), config)
    assert "\n" not in str(error.value)


def test_the_clutter_renderer_adds_a_disc_at_a_place_of_its_own():
    size = 32
    theta = jnp.linspace(-3.0, 3.0, 7)
    rods = np.asarray(obs.render_angles(theta, size))
    cluttered = np.asarray(obs.render_cluttered_angles(theta, size))
    # the rod is all there, and beside it a disc of 2.5 pixels' radius (pi 2.5^2 = 19.6
    # pixels where it does not overlap the rod)
    assert np.all(cluttered >= rods)
    extra = (cluttered - rods).reshape(7, -1).sum(axis=1)
    assert np.all(extra < 1.1 * math.pi * 2.5 ** 2)
    assert np.median(extra) > 0.8 * math.pi * 2.5 ** 2
    # the disc is lit at the centre _clutter_centres gives (rod lengths -> pixels)
    centres = np.asarray(obs._clutter_centres(theta))
    column = np.floor((centres[:, 0] * obs.ROD_LENGTH + 1.0) / 2.0 * size).astype(int)
    row = np.floor((1.0 - centres[:, 1] * obs.ROD_LENGTH) / 2.0 * size).astype(int)
    assert np.all(cluttered[np.arange(7), row, column] == 1.0)
    # an observation is a function of the state: the same state, the same image
    states = jnp.array([[0.3, 1.0], [0.3, 1.0], [-2.0, 0.5]])
    images = np.asarray(obs.observe("clutter", states, size))
    assert images.shape == (3, 2 * size * size)
    np.testing.assert_array_equal(images[0], images[1])
    assert not np.array_equal(images[0], images[2])
    # the moments see the disc as much as the rod: the mean is pulled off the rod's axis
    config = obs.default_encoder("pixels")
    plain = np.asarray(enc.frame_moments(jnp.asarray(rods.reshape(7, -1)), config))[:, :2]
    moved = np.asarray(enc.frame_moments(jnp.asarray(cluttered.reshape(7, -1)), config))[:, :2]
    assert np.median(np.linalg.norm(moved - plain, axis=1)) > 0.05


def test_keypoints_by_hand_and_their_convolutions_against_lax():
    key = jax.random.key(3)
    image = jax.random.normal(key, (3, 32, 32))
    for size, stride in ((5, 2), (3, 1)):
        weights = jax.random.normal(jax.random.fold_in(key, size), (4, 3 * size * size))
        pad = size // 2
        expected = jax.lax.conv_general_dilated(
            image[None], weights.reshape(4, 3, size, size), (stride, stride),
            [(pad, pad), (pad, pad)])[0]
        np.testing.assert_allclose(enc._convolve(image, weights, size, stride), expected,
                                   atol=1e-4)
    # Both convolutions pass the centre pixel alone: each map is the frame, sampled every
    # second pixel, and a sharp soft-argmax puts the point on its one bright spot.
    config = enc.EncoderConfig(frame_shape=(32, 32), pool=4, keypoints=1, channels=1)
    points = enc.FeaturePoints(config, key)
    points = eqx.tree_at(lambda p: (p.first, p.first_bias, p.second, p.second_bias,
                                    p.sharpness), points,
                         (jnp.zeros((1, 25)).at[0, 12].set(1.0), jnp.zeros(1),
                          jnp.zeros((1, 9)).at[0, 4].set(1.0), jnp.zeros(1),
                          jnp.asarray(math.log(50.0))))
    frame = np.zeros((32, 32), np.float32)
    frame[8:11, 20:23] = 1.0  # sampled at rows 8 and 10 and columns 20 and 22
    # rows 4 and 5 and columns 10 and 11 of the 16 x 16 maps: x and y (up) both 0.375
    np.testing.assert_allclose(points(jnp.asarray(frame.ravel())), [0.375, 0.375], atol=1e-3)


def test_keypoint_encoder_gradients_reach_the_convolutions_and_its_fit_learns():
    config = dataclasses.replace(obs.default_encoder("clutter"), keypoints=2, channels=4)
    _, _, demos = _observed_pairs("clutter", n=12, fraction=0.2)
    data = enc.encoder_data(demos, config)
    shift, scale, gain = enc._standardiser(enc.training_frames(data), config)
    assert config.phi_dim == 4 and config.input_dim == 8 * 8
    encoder, decoder = enc._networks(jax.random.key(0), config)
    points = enc.FeaturePoints(config, jax.random.key(1), gain)
    targets = (enc.frame_inputs(data.frames.reshape(-1, config.frame_dim), config)
               - shift) / scale

    def reconstruction(parts):
        points, encoder, decoder = parts
        read = jax.vmap(points)(data.frames.reshape(-1, config.frame_dim))
        return jnp.mean((jax.vmap(decoder)(jax.vmap(encoder)(read)) - targets) ** 2)

    grads = eqx.filter_jit(eqx.filter_grad(reconstruction))((points, encoder, decoder))[0]
    for name in ("first", "first_bias", "second", "second_bias", "sharpness"):
        leaf = np.asarray(getattr(grads, name))
        assert np.all(np.isfinite(leaf)) and np.abs(leaf).max() > 0, name
    assert float(grads.gain) == 0.0  # a constant of the training frames
    # ... and the fit itself, keypoints and all, lowers its loss (frames predicted too)
    config = dataclasses.replace(config, steps=200, predict_frames=True)
    _, untrained = enc.make_train(dataclasses.replace(config, steps=1), 1)(
        jax.random.key(0), data, shift, scale, gain)
    _, trained = enc.make_train(config, 1)(jax.random.key(0), data, shift, scale, gain)
    assert float(trained) < 0.5 * float(untrained)  # reached 0.2 of it


def test_the_encoder_fit_learns_and_ignores_padding():
    config = dataclasses.replace(obs.default_encoder("range"), steps=400)
    _, _, demos = _observed_pairs("range", n=60, fraction=0.2)
    data = enc.encoder_data(demos, config)  # 60 pairs: one whole batch
    shift, scale, gain = enc._standardiser(enc.training_frames(data), config)
    train = enc.make_train(config, 1)
    _, untrained = enc.make_train(dataclasses.replace(config, steps=1), 1)(
        jax.random.key(0), data, shift, scale, gain)
    encoder, trained = train(jax.random.key(0), data, shift, scale, gain)
    assert float(trained) < 0.2 * float(untrained)  # reached 0.03 of it
    # rows of weight 0 (a stack's padding) change nothing
    padded = enc.EncoderData(*(jnp.concatenate([a, 100.0 * jnp.ones((20,) + a.shape[1:])])
                               for a in data[:3]),
                             jnp.concatenate([data.weights, jnp.zeros(20)]))
    encoder_padded, loss_padded = train(jax.random.key(0), padded, shift, scale, gain)
    assert float(loss_padded) == pytest.approx(float(trained), rel=1e-4)
    np.testing.assert_allclose(jax.vmap(encoder_padded)(jnp.asarray(demos.states)),
                               jax.vmap(encoder)(jnp.asarray(demos.states)), rtol=1e-3,
                               atol=1e-4)


def test_the_prediction_term_enters_the_loss():
    config = dataclasses.replace(obs.default_encoder("range"), steps=1, learning_rate=1e-12,
                                 code_penalty=0.0)
    _, _, demos = _observed_pairs("range", n=60, fraction=0.2)
    data = enc.encoder_data(demos, config)
    shift, scale, gain = enc._standardiser(enc.training_frames(data), config)
    only_prediction = enc.make_train(dataclasses.replace(config, prediction_weight=1.0), 1)
    without = enc.make_train(dataclasses.replace(config, prediction_weight=0.0), 1)
    _, with_loss = only_prediction(jax.random.key(0), data, shift, scale, gain)
    _, without_loss = without(jax.random.key(0), data, shift, scale, gain)
    assert float(with_loss) > float(without_loss)  # the term is there and positive
    # scored on the frames, through the decoder: another term, positive too
    on_frames = enc.make_train(dataclasses.replace(config, prediction_weight=1.0,
                                                   predict_frames=True), 1)
    _, frames_loss = on_frames(jax.random.key(0), data, shift, scale, gain)
    assert float(frames_loss) > float(without_loss) and float(frames_loss) != float(with_loss)
    # ... and that term by hand, on the fit's starting networks (a step of size 1e-12 leaves
    # them): the decoder's image of the control-affine step's code against the next frame
    init_key, head_key, _ = jax.random.split(jax.random.key(0), 3)
    encoder, decoder = enc._networks(init_key, config)
    head = eqx.nn.MLP(config.latent_dim, 2 * config.frame_latent, 64, 2, activation=jnp.tanh,
                      key=head_key)
    k = config.frame_latent
    codes = jax.vmap(jax.vmap(encoder))((data.frames - shift) / scale)
    out = jax.vmap(head)(jnp.concatenate([codes[:, 0], codes[:, 0] - codes[:, 1]], axis=1))
    predicted = 2 * codes[:, 0] - codes[:, 1] + out[:, :k] + out[:, k:] * data.controls
    by_hand = jnp.mean((jax.vmap(decoder)(predicted) - (data.next_frames - shift) / scale) ** 2)
    assert float(frames_loss) - float(without_loss) == pytest.approx(float(by_hand), rel=1e-4)


def test_a_fitted_policy_runs_on_observations_and_depends_on_them():
    config = dataclasses.replace(obs.default_encoder("range"), steps=300)
    task, _, demos = _observed_pairs("range", n=60, fraction=0.2)
    encoders = enc.fit_encoders([demos, demos], [0, 1], config)
    latent = enc.encoded(take(encoders, 0), demos)
    assert latent.states.shape == (60, 6) and latent.next_states.shape == (60, 6)
    system = task.nominal_system()
    stacked, _ = fit_stack(system, [latent, latent], ["bc", "bc"], [0, 1],
                           [mixioc.FitConfig(max_steps=50)] * 2)
    policy = enc.EncodedPolicy(encoders, stacked)
    assert policy.count == 2
    first, second = demos.states[:5], demos.states[5:10]
    observations = jnp.asarray(np.concatenate([first, second]))
    controls = policy(observations)
    assert controls.shape == (10, 1)
    # each fit reads its share of the observations through its own encoder
    own = stacked(jnp.asarray(np.concatenate([enc.encode(take(encoders, 0), first),
                                              enc.encode(take(encoders, 1), second)])))
    np.testing.assert_allclose(controls, own, rtol=1e-5, atol=1e-6)
    swapped = stacked(jnp.asarray(np.concatenate([enc.encode(take(encoders, 1), first),
                                                  enc.encode(take(encoders, 0), second)])))
    assert np.abs(np.asarray(swapped - own)).max() > 1e-3
    assert np.ptp(np.asarray(controls[:5])) > 0  # different observations, different controls
    # where the control is inside the bounds it answers to its own observation, through the
    # encoder (a nonzero Jacobian), and to no other row's
    row = int(np.argmin(np.abs(np.asarray(controls[:, 0]))))
    assert abs(float(controls[row, 0])) < 1.9
    jacobian = np.asarray(jax.jacobian(lambda o: policy(o)[row, 0])(observations))
    assert np.all(np.isfinite(jacobian)) and np.abs(jacobian[row]).max() > 0
    assert np.abs(np.delete(jacobian, row, axis=0)).max() == 0.0


def test_the_range_latent_encodes_the_angle_on_a_small_budget():
    config = dataclasses.replace(obs.default_encoder("range"), steps=1500)
    task, expert, demos = _observed_pairs("range", n=200, fraction=0.1)
    encoder = enc.fit_encoder(demos, seed=0, config=config)
    observations, targets = task.probe_targets(expert)
    r2 = enc.probe_r2(enc.encode(encoder, observations), targets)
    # Reached 0.98 and 0.99 for cos and sin (the speed is read linearly far worse: the
    # latent holds it as a difference of codes, phi'(theta) theta_dot dt).
    assert r2[0] > 0.9 and r2[1] > 0.9


def test_probe_r2_known_answers():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(400, 3))
    exact = z @ np.array([[1.0], [2.0], [-1.0]]) + 3.0
    assert enc.probe_r2(z, exact)[0] == pytest.approx(1.0)
    assert abs(enc.probe_r2(z, rng.normal(size=(400, 1)))[0]) < 0.1
    with pytest.raises(mixioc.MixiocError, match="needs at least"):
        enc.probe_r2(z[:6], exact[:6])


@pytest.mark.parametrize("bad, message", [
    (np.zeros((4, 2 * 31 * 31)), r"shape \(n, 2048\)"),      # a 31 x 31 image
    (np.zeros((4, 3 * 32 * 32)), r"2 frames of \(32, 32\)"),  # a stack of three
    (np.zeros((0, 2 * 32 * 32)), "no observations"),
    (np.full((4, 2 * 32 * 32), np.nan), "NaN"),
])
def test_bad_observations_are_refused_in_one_line(bad, message):
    config = obs.default_encoder("pixels")
    with pytest.raises(mixioc.MixiocError, match=message) as error:
        enc.check_observations(bad, config)
    assert "\n" not in str(error.value)


def test_bad_encoder_settings_are_refused():
    for change in [dict(pool=3), dict(frames=0), dict(hidden=(32, 16)),
                   dict(frame_shape=(6,), pool=2), dict(learning_rate=0.0),
                   dict(frame_shape=(6,), pool=1, keypoints=4), dict(keypoints=-1),
                   dict(keypoints=4, channels=0),
                   dict(predict_frames=True, prediction_weight=0.0)]:
        with pytest.raises(mixioc.MixiocError):
            dataclasses.replace(enc.EncoderConfig(), **change).validate()
    with pytest.raises(mixioc.MixiocError, match="unknown sensor"):
        obs.ObservedPendulumTask(sensor="sonar")
    with pytest.raises(mixioc.MixiocError, match="must divide"):
        dataclasses.replace(obs.default_encoder("pixels"), pool=5).validate()
    with pytest.raises(mixioc.MixiocError, match="frame_shape must be"):
        obs.ObservedPendulumTask(sensor="pixels", size=0)
    with pytest.raises(mixioc.MixiocError, match=r"shape \(\.\.\., 2\)"):
        obs.observe("range", np.zeros((4, 3)))
    with pytest.raises(mixioc.MixiocError, match="next_states"):
        enc.fit_encoder(dataclasses.replace(_observed_pairs("range", n=10)[2], next_states=None),
                        config=obs.default_encoder("range"))


def test_observed_tasks_pair_with_the_state_task():
    from mixioc.experiments.task_protocols import sweep_protocol

    learned = mixioc.get_task("pendulum-learned")
    for name in ("pendulum-pixels", "pendulum-range"):
        task = mixioc.get_task(name)
        assert task.draws() == learned.draws()  # `mixioc compare` pairs them seed by seed
        assert task.state_dim == task.encoder_config.latent_dim and task.periods == ()
        assert sweep_protocol(task)["dynamics_fractions"] == ()
    # settings added later stay out of a sweep's fingerprint at their defaults (older folders
    # resume), and are in it where a task sets them
    assert '"keypoints"' not in mixioc.get_task("pendulum-pixels").fingerprint()
    assert '"keypoints": 8' in obs.PENDULUM_CLUTTER.fingerprint()


# One sensor end to end (the images' encoder is the cheaper one to train); the range
# readings' encoder and its fits are tested through `mixioc fit`
# (test_fit_with_an_encoder_saves_a_model_that_reads_observations).
@pytest.mark.parametrize("name", ["pendulum-pixels"])
def test_reproduce_an_observed_task(name, tmp_path, capsys):
    from mixioc.cli import main

    out = tmp_path / "sweep"
    status = main(["reproduce", name, "--out", str(out), "--n-pairs", "30", "--seeds", "0,1",
                   "--methods", "iocfdmq,bc", "--suboptimal-fractions", "0.1", "--episodes",
                   "3", "--max-steps", "50", "--no-progress"])
    assert status == 0
    import csv

    with (out / "results.csv").open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert sorted(r["method"] for r in rows) == ["bc", "bc", "iocfdmq", "iocfdmq"]
    for row in rows:
        for column in ("average_return", "policy_error") + obs.probe_columns():
            assert math.isfinite(float(row[column]))
    assert (out / f"returns_{name}.png").is_file() and "probe" in (out / "table.md").read_text()


def test_fit_with_an_encoder_saves_a_model_that_reads_observations(tmp_path, capsys):
    from mixioc.cli import main

    task, expert, demos = _observed_pairs("range", n=150, fraction=0.1)
    path = tmp_path / "range.npz"
    demos.save(path)
    model_path = tmp_path / "model.npz"
    # the encoder is the subject here, not the joint fit (the default on a learned latent)
    quick = ["--set", "max_steps=200", "--encoder-set", "steps=200", "--set",
             "joint_dynamics=false"]
    assert main(["fit", str(path), "--env", "pendulum-range", "--out", str(model_path),
                 *quick]) == 0
    assert "in the latent of an encoder learned from them" in capsys.readouterr().out
    model = mixioc.load(model_path)
    assert model.encoder.config == dataclasses.replace(task.encoder_config, steps=200)
    observations = demos.states[:7]
    latent = model.encode(observations)
    assert latent.shape == (7, task.encoder_config.latent_dim)
    assert np.all(np.std(latent, axis=0) > 0)  # observations of other states, other codes
    np.testing.assert_allclose(model.encode(observations[3]), latent[3], rtol=1e-5, atol=1e-6)
    # The policy of observations, numpy and JAX, is V's closed form at their latent.
    controls = model.policy(observations)
    np.testing.assert_allclose(np.asarray(model.policy_fn()(jnp.asarray(observations))),
                               controls, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(model._latent_policy()(jnp.asarray(latent))),
                               controls, rtol=1e-5, atol=1e-6)
    assert model.value(observations).shape == (7,) and model.policy(observations[0]).shape == (1,)
    # Saved again and read back: the same controls, bit for bit.
    model.save(tmp_path / "again.npz")
    np.testing.assert_array_equal(mixioc.load(tmp_path / "again.npz").policy(observations),
                                  controls)
    # ... and it runs on the task, which renders its observations as it goes.
    assert main(["evaluate", str(model_path), "--episodes", "2"]) == 0
    assert "normalised score" in capsys.readouterr().out
    # A frame's shape given for a task that knows none: the range task's own layout.
    from mixioc.cli import build_parser
    from mixioc.cli.fit import _encoder_config

    args = build_parser().parse_args(["fit", str(path), "--env", "pendulum-learned",
                                      "--encoder", "6", "--out", "x.npz"])
    assert _encoder_config(args, pendulum.PendulumTask(learned_dynamics=True)) == (
        task.encoder_config)
    args = build_parser().parse_args(["fit", str(path), "--env", "x", "--encoder", "32x32",
                                      "--frames", "3", "--out", "x.npz"])
    assert _encoder_config(args, pendulum.PendulumTask()) == enc.EncoderConfig(
        frame_shape=(32, 32), frames=3, pool=2)
    args = build_parser().parse_args(["fit", str(path), "--env", "x", "--encoder", "32x32",
                                      "--encoder-set", "moments=true", "--encoder-set",
                                      "pool=32", "--out", "x.npz"])
    assert _encoder_config(args, pendulum.PendulumTask()) == enc.EncoderConfig(
        frame_shape=(32, 32), frames=2, pool=32, moments=True)
    args = build_parser().parse_args(["fit", str(path), "--env", "x", "--encoder", "32x32",
                                      "--encoder-set", "keypoints=8", "--encoder-set",
                                      "pool=4", "--out", "x.npz"])
    assert _encoder_config(args, pendulum.PendulumTask()) == enc.EncoderConfig(
        frame_shape=(32, 32), frames=2, pool=4, keypoints=8)
    args = build_parser().parse_args(["fit", str(path), "--env", "x", "--encoder", "6",
                                      "--encoder-set", "moments=true", "--out", "x.npz"])
    with pytest.raises(mixioc.MixiocError, match="moments are an image's"):
        _encoder_config(args, pendulum.PendulumTask())
    with pytest.raises(mixioc.MixiocError, match=r"must have shape \(n, 12\)"):
        model.policy(np.zeros((3, 5)))
    # evaluate runs a model only on a task that gives its observations.
    from mixioc.cli.evaluate import _check_observations

    _check_observations(model_path, model, task)
    with pytest.raises(mixioc.MixiocError, match=r"2 frames of \(6,\), and pendulum-pixels "
                                                 r"gives 2 frames of \(32, 32\)"):
        _check_observations(model_path, model, obs.PENDULUM_PIXELS)
    with pytest.raises(mixioc.MixiocError, match="and pendulum-learned gives states"):
        _check_observations(model_path, model, pendulum.PendulumTask(learned_dynamics=True))
    assert main(["evaluate", str(model_path), "--env", "pendulum-pixels"]) == 2
    assert "was fitted for pendulum-range" in capsys.readouterr().err
    states_only = mixioc.load(model_path)
    states_only.encoder = None  # a model of (latent) states
    with pytest.raises(mixioc.MixiocError, match="reads states, and pendulum-range gives"):
        _check_observations(model_path, states_only, task)
    # A corrupt encoder array is refused when the file is read.
    with np.load(model_path) as stored:
        arrays = dict(stored)
    arrays["encoder_leaf_0"] = np.full_like(arrays["encoder_leaf_0"], np.nan)
    np.savez(tmp_path / "broken.npz", **arrays)
    with pytest.raises(mixioc.MixiocError, match="encoder array 0"):
        mixioc.load(tmp_path / "broken.npz")


def test_a_keypoint_model_is_saved_and_read_back(tmp_path):
    """Through the library path `mixioc fit` runs (`fitting.fit_model`), on tiny budgets;
    `--encoder-set keypoints=8` reaching the encoder's settings, and `mixioc fit` with an
    encoder end to end, are tested above."""
    from mixioc.experiments.fitting import fit_model
    from mixioc.experiments.protocols import fit_defaults

    _, _, demos = _observed_pairs("clutter", n=30, fraction=0.1)
    task = mixioc.get_task("pendulum-pixels")
    encoder = dataclasses.replace(task.encoder_config, steps=5, keypoints=2, channels=2,
                                  pool=4, moments=False)
    encoder.validate()
    config = fit_defaults(task, "iocfdmq").replace(max_steps=5, joint_dynamics=False)
    model_path = tmp_path / "model.npz"
    fit_model(task, demos, "iocfdmq", 0, config, encoder=encoder,
              dynamics=mixioc.DynamicsConfig(steps=20)).save(model_path)
    model = mixioc.load(model_path)
    assert model.encoder.config.keypoints == 2 and model.encoder.points is not None
    observations = demos.states[:5]
    # phi reads each frame's 2 points (x, y); z is the usual code and its difference
    assert model.encoder.frames_of(jnp.asarray(observations[0])).shape == (2, 2 * 2)
    assert model.encode(observations).shape == (5, model.encoder.config.latent_dim)
    controls = model.policy(observations)
    model.save(tmp_path / "again.npz")
    np.testing.assert_array_equal(mixioc.load(tmp_path / "again.npz").policy(observations),
                                  controls)


def test_fit_with_an_encoder_refuses_bad_input_in_one_line(tmp_path, capsys):
    from mixioc.cli import main

    task, expert, demos = _observed_pairs("range", n=40)
    path = tmp_path / "range.npz"
    demos.save(path)
    dataclasses.replace(demos, next_states=None).save(tmp_path / "no-next.npz")
    out = ["--out", str(tmp_path / "m.npz")]
    cases = [
        ([str(path), "--env", "pendulum-range", "--encoder", "32x32"],
         "must have shape (n, 2048)"),
        ([str(path), "--env", "pendulum-learned"], "pendulum-learned has d_x = 2"),
        ([str(path), "--env", "pendulum-range", "--frames", "3"], "--frames needs --encoder"),
        ([str(path), "--env", "pendulum-learned", "--encoder-set", "steps=9"],
         "pendulum-learned has no encoder"),
        ([str(path), "--env", "pendulum-range", "--encoder-set", "frames=3"],
         "the layout is given by --encoder"),
        ([str(path), "--env", "pendulum-learned", "--encoder", "six"], "HxW or D"),
        ([str(path), "--env", "pendulum-range", "--encoder-set", "nope=1"],
         "unknown setting 'nope' in --encoder-set"),
        ([str(path), "--env", "pendulum-range", "--encoder-set", "pool=4"], "pool 4 must"),
        ([str(path), "--system", "pendulum", "--encoder", "6"], "--encoder is for --env"),
        ([str(tmp_path / "no-next.npz"), "--env", "pendulum-range"], "need next states"),
    ]
    for argv, message in cases:
        assert main(["fit", *argv, *out]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (argv, err)
    assert not (tmp_path / "m.npz").exists()
