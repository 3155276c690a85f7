"""The SMPL loader, checked against the smplx package on files the test writes itself."""

import importlib.util
import pickle
import sys
import types

import numpy as np
import pytest
import torch

from mirror_pose_ros.body.io import load_body_model, ModelFileError, read_smpl_file

# (only the comparisons with smplx need it; the loader's own checks run without it)
needs_smplx = pytest.mark.skipif(importlib.util.find_spec('smplx') is None,
                                 reason='smplx not installed')
V = 6890


def random_smpl_arrays(seed=0):
    """A random model in SMPL's exact layout (keys, shapes, dtypes); not a body."""
    g = np.random.default_rng(seed)
    weights = g.random((V, 24)) ** 4
    weights /= weights.sum(1, keepdims=True)
    j_reg = g.random((24, V)) * (g.random((24, V)) < 0.01)
    j_reg /= j_reg.sum(1, keepdims=True)
    kintree = np.array([[4294967295, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14,
                         16, 17, 18, 19, 20, 21], list(range(24))], dtype=np.int64)
    return {
        'v_template': g.normal(scale=0.3, size=(V, 3)),
        'shapedirs': g.normal(scale=0.01, size=(V, 3, 10)),
        'posedirs': g.normal(scale=0.005, size=(V, 3, 207)),
        'J_regressor': j_reg,
        'weights': weights,
        'kintree_table': kintree,
        'f': g.integers(0, V, size=(13776, 3)).astype(np.uint32),
    }


def _fake_module(monkeypatch, name, cls_name, state_of):
    """Register a module holding a picklable class named like chumpy's or scipy's."""
    mod = types.ModuleType(name)

    class Fake:
        def __init__(self, value):
            self.value = value

        def __reduce_ex__(self, protocol):
            import copyreg
            return copyreg._reconstructor, (type(self), object, None), state_of(self.value)

    Fake.__name__ = Fake.__qualname__ = cls_name
    Fake.__module__ = name
    setattr(mod, cls_name, Fake)
    parts = name.split('.')
    for i in range(1, len(parts)):
        parent = '.'.join(parts[:i])
        if parent not in sys.modules:
            monkeypatch.setitem(sys.modules, parent, types.ModuleType(parent))
    monkeypatch.setitem(sys.modules, name, mod)
    return Fake


def write_official_style_pkl(path, arrays, monkeypatch):
    """A pickle like the official SMPL files: chumpy arrays and a scipy csc J_regressor."""
    ch = _fake_module(monkeypatch, 'chumpy.ch', 'Ch',
                      lambda a: {'x': a, '_dirty_vars': set(), '_itr': None})

    def csc_state(a):
        cols = [np.nonzero(a[:, j])[0] for j in range(a.shape[1])]
        indptr = np.cumsum([0] + [len(c) for c in cols])
        data = np.concatenate([a[c, j] for j, c in enumerate(cols)])
        return {'_shape': a.shape, 'data': data, 'indices': np.concatenate(cols),
                'indptr': indptr, 'maxprint': 50}

    csc = _fake_module(monkeypatch, 'scipy.sparse.csc', 'csc_matrix', csc_state)
    obj = dict(arrays)
    for key in ('v_template', 'shapedirs', 'posedirs', 'weights'):
        obj[key] = ch(arrays[key])
    obj['J_regressor'] = csc(arrays['J_regressor'])
    obj['bs_type'] = 'lrotmin'
    with open(path, 'wb') as fh:
        pickle.dump(obj, fh, protocol=2)


@pytest.fixture(scope='module')
def arrays():
    return random_smpl_arrays()


def _params(batch=3):
    g = torch.Generator().manual_seed(7)
    return dict(betas=torch.randn(batch, 10, generator=g),
                body_pose=0.5 * torch.randn(batch, 69, generator=g),
                global_orient=torch.randn(batch, 3, generator=g),
                transl=torch.randn(batch, 3, generator=g))


def _smplx_reference(path, p):
    import smplx
    ref = smplx.SMPL(model_path=str(path), num_betas=10, batch_size=p['betas'].shape[0])
    with torch.no_grad():
        out = ref(betas=p['betas'], body_pose=p['body_pose'],
                  global_orient=p['global_orient'], transl=p['transl'])
    return out.vertices, out.joints[:, :24]


@needs_smplx
@pytest.mark.parametrize('kind', ['npz', 'official-pkl'])
def test_loader_matches_smplx(tmp_path, arrays, kind, monkeypatch):
    plain = tmp_path / 'SMPL_NEUTRAL_plain.pkl'  # what smplx reads (plain numpy)
    with open(plain, 'wb') as fh:
        pickle.dump(arrays, fh, protocol=2)
    if kind == 'npz':
        path = tmp_path / 'SMPL_NEUTRAL.npz'
        np.savez(path, **arrays)
    else:
        path = tmp_path / 'SMPL_NEUTRAL.pkl'
        write_official_style_pkl(path, arrays, monkeypatch)
        assert b'chumpy.ch' in path.read_bytes() and b'csc_matrix' in path.read_bytes()
        monkeypatch.delitem(sys.modules, 'chumpy.ch')  # the loader must not need them
        monkeypatch.delitem(sys.modules, 'scipy.sparse.csc')
    p = _params()
    ref_v, ref_j = _smplx_reference(plain, p)
    model = load_body_model(path)
    assert model.posedirs is not None and model.num_vertices == V
    with torch.no_grad():
        out = model(**p, keypoint_format='smpl24', return_vertices=True)
    assert (out.vertices - ref_v).abs().max() < 1e-5
    assert (out.joints - ref_j).abs().max() < 1e-5


def test_smpl_keypoint_path_with_pose_correctives(tmp_path, arrays):
    path = tmp_path / 'SMPL_NEUTRAL.npz'
    np.savez(path, **arrays)
    model = load_body_model(tmp_path)  # a folder works too
    p = _params(2)
    fast = model(**p)
    full = model(**p, return_vertices=True)
    assert (fast.keypoints - full.keypoints).abs().max() < 1e-5
    # The nose of SMPL's BODY_25 is vertex 332.
    assert (full.keypoints[:, 0] - full.vertices[:, 332]).abs().max() < 1e-6


def test_loader_errors_name_the_problem(tmp_path, arrays):
    bad = dict(arrays)
    del bad['weights']
    np.savez(tmp_path / 'partial.npz', **bad)
    with pytest.raises(ModelFileError, match=r"missing \['weights'\]"):
        read_smpl_file(tmp_path / 'partial.npz')
    (tmp_path / 'junk.pkl').write_bytes(b'not a pickle')
    with pytest.raises(ModelFileError, match='junk.pkl: cannot read'):
        read_smpl_file(tmp_path / 'junk.pkl')
    with pytest.raises(ModelFileError, match='no such model file'):
        read_smpl_file(tmp_path / 'absent.npz')
    with pytest.raises(ModelFileError, match='no SMPL_NEUTRAL'):
        empty = tmp_path / 'empty'
        empty.mkdir()
        load_body_model(empty)


@needs_smplx
def test_embedded_model_loads_in_smplx_unchanged(tmp_path, body_model):
    """The embedded file is SMPL's layout: smplx poses it like we do (zero correctives)."""
    with np.load(body_model.source) as z:
        data = {k: z[k] for k in ('v_template', 'shapedirs', 'J_regressor', 'weights',
                                  'kintree_table', 'f')}
    data['posedirs'] = np.zeros((len(data['v_template']), 3, 207), dtype=np.float32)
    path = tmp_path / 'anny.pkl'
    with open(path, 'wb') as fh:
        pickle.dump(data, fh)
    p = _params(2)
    ref_v, ref_j = _smplx_reference(path, p)
    with torch.no_grad():
        out = body_model(**p, return_vertices=True)
    assert (out.vertices - ref_v).abs().max() < 1e-5
    assert (out.joints - ref_j).abs().max() < 1e-5


class _RunsCode:
    """A pickle payload that calls a function on load (pickle's classic code execution)."""

    def __init__(self, func, arg):
        self.func, self.arg = func, arg

    def __reduce__(self):
        return self.func, (self.arg,)


@pytest.mark.parametrize('payload', ['os.system', 'builtins.exec', 'nested'])
def test_a_crafted_model_pickle_is_refused_and_runs_no_code(tmp_path, arrays, payload):
    import os

    marker = tmp_path / 'ran'
    if payload == 'os.system':
        evil = _RunsCode(os.system, f'touch {marker}')
    elif payload == 'builtins.exec':
        evil = _RunsCode(exec, f'open({str(marker)!r}, "w").close()')
    else:  # hidden among real arrays, as one more key of a valid model
        evil = dict(arrays, extra=_RunsCode(os.system, f'touch {marker}'))
    path = tmp_path / 'SMPL_EVIL.pkl'
    with open(path, 'wb') as fh:
        pickle.dump(evil, fh, protocol=2)
    with pytest.raises(ModelFileError, match='refused to load'):
        read_smpl_file(path)
    assert not marker.exists()
