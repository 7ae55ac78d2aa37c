"""Malformed input, tried systematically: every loader and entry point refuses it with one
`MixiocError` (through the CLI: exit 2, one line, no traceback) and damages nothing."""

import io
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import mixioc
from mixioc import MixiocError

FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

_dtypes = st.sampled_from([np.float32, np.float64, np.int32, np.bool_, np.complex64, "U3",
                           object])
_shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5)


@st.composite
def _arrays(draw):
    dtype = draw(_dtypes)
    shape = draw(_shapes)
    if dtype is object or dtype == "U3":
        return np.full(shape, "x", dtype=object if dtype is object else "U3")
    if dtype is np.complex64:
        return np.zeros(shape, np.complex64)
    elements = (st.floats(allow_nan=True, allow_infinity=True, width=32)
                if np.issubdtype(dtype, np.floating) else None)
    return draw(hnp.arrays(dtype, shape, elements=elements))


@FUZZ
@given(states=_arrays(), controls=_arrays(), optimal=_arrays(),
       episode_ids=st.one_of(st.none(), _arrays()), next_states=st.one_of(st.none(), _arrays()))
def test_demonstrations_accept_only_well_formed_arrays(states, controls, optimal, episode_ids,
                                                       next_states):
    try:
        demos = mixioc.Demonstrations(states, controls, optimal, episode_ids, next_states)
    except MixiocError:
        return
    # Accepted: then it is consistent, finite and typed as documented.
    assert demos.n >= 1 and demos.controls.shape[0] == demos.n
    assert demos.optimal.dtype == np.bool_ and demos.optimal.shape == (demos.n,)
    assert np.all(np.isfinite(demos.states)) and np.all(np.isfinite(demos.controls))


@FUZZ
@given(data=st.data())
def test_ragged_and_zero_length_inputs_refused(data):
    n = data.draw(st.integers(0, 6))
    rows = data.draw(st.lists(st.lists(st.floats(-1, 1), min_size=0, max_size=3),
                              min_size=n, max_size=n))
    try:
        mixioc.Demonstrations(rows, np.zeros((n, 1)), np.ones(n, bool))
    except MixiocError:
        return
    assert n >= 1 and len({len(r) for r in rows}) == 1 and len(rows[0]) >= 1


@pytest.fixture(scope="module")
def model_bytes(tmp_path_factory):
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-3, 3, 60), rng.uniform(-3, 3, 60)])
    demos = mixioc.Demonstrations(states, np.clip(-states[:, :1], -2, 2), np.ones(60, bool))
    path = tmp_path_factory.mktemp("model") / "m.npz"
    mixioc.fit(mixioc.pendulum_system(), demos, method="bc", max_steps=20,
               hidden=(8, 8)).save(path)
    return path.read_bytes()


def test_model_file_cut_at_every_byte_offset_is_refused(tmp_path, model_bytes):
    path = tmp_path / "cut.npz"
    refused = 0
    for offset in range(len(model_bytes)):
        path.write_bytes(model_bytes[:offset])
        with pytest.raises(MixiocError):
            mixioc.load(path)
        refused += 1
    assert refused == len(model_bytes)  # every one of the cuts (about 5 KB of offsets)


@FUZZ
@given(position=st.integers(0, 10**9), value=st.integers(0, 255))
def test_model_file_with_a_changed_byte_loads_identically_or_is_refused(tmp_path, model_bytes,
                                                                        position, value):
    position %= len(model_bytes)
    damaged = bytearray(model_bytes)
    damaged[position] = value
    path = tmp_path / "byte.npz"
    path.write_bytes(bytes(damaged))
    try:
        model = mixioc.load(path)
    except MixiocError:
        return
    # Zip CRCs cover the arrays, so an accepted file holds the same numbers (a change in zip
    # metadata that nothing reads can survive).
    original = tmp_path / "original.npz"
    original.write_bytes(model_bytes)
    probe = np.array([[0.1, 0.2], [-1.0, 2.0]])
    np.testing.assert_array_equal(model.policy(probe), mixioc.load(original).policy(probe))


def test_a_file_of_another_kind_is_refused(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, states=np.zeros((3, 2)))
    with pytest.raises(MixiocError, match="not a mixioc file"):
        mixioc.Demonstrations.load(path)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("readme.txt", "hello")
    path.write_bytes(buffer.getvalue())
    with pytest.raises(MixiocError):
        mixioc.load(path)


def test_dataset_of_another_task_refused():
    demos = mixioc.Demonstrations(np.zeros((5, 3)), np.zeros((5, 1)), np.ones(5, bool))
    with pytest.raises(MixiocError, match="d_x = 3"):
        mixioc.fit(mixioc.pendulum_system(), demos)


@FUZZ
@given(states=hnp.arrays(np.float64, st.tuples(st.integers(1, 4), st.just(2)),
                         elements=st.floats(-1e6, 1e6)))
def test_policy_far_outside_the_data_is_finite_and_bounded(model_bytes, tmp_path, states):
    path = tmp_path / "m.npz"
    path.write_bytes(model_bytes)
    controls = mixioc.load(path).policy(states)
    assert np.all(np.isfinite(controls)) and np.all(np.abs(controls) <= 2.0)


@FUZZ
@given(payload=st.binary(min_size=0, max_size=400))
def test_cli_refuses_garbage_files_in_one_line(tmp_path, capsys, payload):
    from mixioc.cli import main

    demos_path, out = tmp_path / "garbage.npz", tmp_path / "model.npz"
    demos_path.write_bytes(payload)
    out.write_bytes(b"keep me")
    status = main(["fit", str(demos_path), "--system", "pendulum", "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith("mixioc: error:") and err.count("\n") == 1 and "Traceback" not in err
    assert out.read_bytes() == b"keep me"


@pytest.fixture(scope="module")
def expert_bytes(tmp_path_factory):
    from mixioc.tasks import pendulum

    folder = tmp_path_factory.mktemp("expert")
    pendulum.solve_expert(grid=21, cache_dir=folder)
    (path,) = folder.glob("*.npz")
    return path.read_bytes()


def _load_expert(path):
    from mixioc.core.hjb import HJBSolution
    from mixioc.tasks import pendulum

    return HJBSolution.load(path, mixioc.pendulum_system(), pendulum.state_reward,
                            pendulum._step_bounded)


def test_hjb_solution_cut_at_every_byte_offset_is_refused(tmp_path, expert_bytes):
    path = tmp_path / "cut.npz"
    for offset in range(0, len(expert_bytes)):
        path.write_bytes(expert_bytes[:offset])
        with pytest.raises(MixiocError):
            _load_expert(path)
    path.write_bytes(expert_bytes)
    assert _load_expert(path).values.shape == (21, 21)


@FUZZ
@given(payload=st.binary(min_size=0, max_size=300))
def test_every_loader_refuses_garbage_bytes(tmp_path, payload):
    path = tmp_path / "garbage.npz"
    path.write_bytes(payload)
    for loader in (mixioc.Demonstrations.load, mixioc.load, _load_expert):
        with pytest.raises(MixiocError):
            loader(path)


def test_demonstration_file_cut_at_every_byte_offset_is_refused(tmp_path):
    rng = np.random.default_rng(1)
    demos = mixioc.Demonstrations(rng.normal(size=(20, 2)), rng.normal(size=(20, 1)),
                                  rng.random(20) > 0.3, np.arange(20) // 4,
                                  rng.normal(size=(20, 2)))
    whole = tmp_path / "d.npz"
    demos.save(whole)
    data = whole.read_bytes()
    path = tmp_path / "cut.npz"
    for offset in range(len(data)):
        path.write_bytes(data[:offset])
        with pytest.raises(MixiocError):
            mixioc.Demonstrations.load(path)
