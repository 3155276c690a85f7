"""Loading SMPL-format body model files, and the embedded default model.

* ``.npz`` in SMPL's layout (``v_template, shapedirs, posedirs, J_regressor,
  weights, kintree_table, f``);
* the official ``.pkl`` files, which hold chumpy arrays and a scipy sparse
  ``J_regressor``: they are read without chumpy or scipy, by an unpickler that
  turns those objects into numpy arrays;
* the embedded Anny-derived model (``data/anny_smpl.npz``, see NOTICE).
"""

import _compat_pickle
import io as _io
import os
import pickle
from pathlib import Path
from typing import Optional

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.body.model import BodyModel, KeypointRegressor

EMBEDDED_MODEL = Path(__file__).parent / 'data' / 'anny_smpl.npz'
SMPL_KEYS = ('v_template', 'shapedirs', 'J_regressor', 'weights', 'kintree_table', 'f')

# Vertex ids of SMPL's 6890-vertex mesh for the face and foot keypoints (the
# convention of SMPLify-X / EasyMocap).
SMPL_VERTEX_IDS = {
    'nose': 332, 'right_eye': 6260, 'left_eye': 2800, 'right_ear': 4071, 'left_ear': 583,
    'left_big_toe': 3216, 'left_small_toe': 3226, 'left_heel': 3387,
    'right_big_toe': 6617, 'right_small_toe': 6624, 'right_heel': 6787,
}
# Keypoints taken from SMPL joints for a user-supplied SMPL file.
SMPL_JOINT_KEYPOINTS = {
    'neck': 'neck', 'mid_hip': 'pelvis', 'left_hip': 'left_hip', 'right_hip': 'right_hip',
    'left_knee': 'left_knee', 'right_knee': 'right_knee', 'left_ankle': 'left_ankle',
    'right_ankle': 'right_ankle', 'left_shoulder': 'left_shoulder',
    'right_shoulder': 'right_shoulder', 'left_elbow': 'left_elbow',
    'right_elbow': 'right_elbow', 'left_wrist': 'left_wrist', 'right_wrist': 'right_wrist',
}


class ModelFileError(ValueError):
    """A body model file that cannot be read or is not in SMPL's layout."""


class _Stub:
    """Stands in for a chumpy or scipy object while unpickling; keeps its state."""

    def __init__(self, *args, **kwargs):
        self.args = args
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def __call__(self, *args, **kwargs):  # some pickles call reconstructors
        return _Stub(*args)


def _stub_to_array(obj):
    if isinstance(obj, _Stub):
        state = obj.state if isinstance(obj.state, dict) else {}
        if 'x' in state:  # chumpy.Ch: the value lives in 'x'
            return np.asarray(state['x'])
        if {'data', 'indices', 'indptr'} <= set(state):  # scipy csc/csr matrix
            shape = tuple(state.get('_shape') or state.get('shape'))
            data, indices, indptr = (np.asarray(state[k]) for k in ('data', 'indices', 'indptr'))
            dense = np.zeros(shape, dtype=np.float64)
            compressed_axis = 1 if obj.kind == 'csc' else 0
            for i in range(len(indptr) - 1):
                sl = slice(indptr[i], indptr[i + 1])
                if compressed_axis == 1:
                    dense[indices[sl], i] = data[sl]
                else:
                    dense[i, indices[sl]] = data[sl]
            return dense
        raise ModelFileError(f'unsupported pickled object with state keys {sorted(state)}')
    return obj


# What an SMPL pickle may name besides chumpy and scipy.sparse (stubbed): numpy arrays,
# dtypes and scalars, and the reconstructor Python 2 pickles use for new-style objects.
_ALLOWED = {
    ('numpy.core.multiarray', '_reconstruct'), ('numpy._core.multiarray', '_reconstruct'),
    ('numpy.core.multiarray', 'scalar'), ('numpy._core.multiarray', 'scalar'),
    ('numpy', 'ndarray'), ('numpy', 'dtype'), ('copyreg', '_reconstructor'),
    ('builtins', 'object'), ('builtins', 'set'), ('builtins', 'frozenset'),
    ('_codecs', 'encode'),  # protocol-2 bytes: encode(str, latin1)
}


class _SMPLUnpickler(pickle.Unpickler):
    """An allow-list unpickler: chumpy and scipy.sparse objects become inert stubs, numpy
    arrays load as usual, and every other class or function a pickle names is refused
    (a crafted file cannot run code: pickle calls what find_class returns)."""

    def find_class(self, module, name):
        if module == 'chumpy' or module.startswith('chumpy.'):
            return type('Ch', (_Stub,), {'kind': 'ch'})
        if module.startswith('scipy.sparse'):
            kind = 'csc' if 'csc' in name else 'csr' if 'csr' in name else name
            return type(name, (_Stub,), {'kind': kind})
        # Python 2 names (copy_reg, __builtin__) as the default find_class maps them
        key = _compat_pickle.NAME_MAPPING.get((module, name))
        module, name = key if key else (_compat_pickle.IMPORT_MAPPING.get(module, module),
                                        name)
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f'refused to load {module}.{name} (not part of an '
                                     'SMPL model file)')


def read_smpl_file(path):
    """Read an SMPL-format model file into a dict of numpy arrays.

    Args:
        path: ``.npz`` or ``.pkl`` (official SMPL pickles, chumpy not needed).
    Raises:
        ModelFileError: unreadable file or missing SMPL keys (named in the message).
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f'{path}: no such model file')
    try:
        if path.suffix == '.npz':
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        elif path.suffix == '.pkl':
            with open(path, 'rb') as fh:
                raw = _SMPLUnpickler(_io.BytesIO(fh.read()), encoding='latin1').load()
            data = {k: _stub_to_array(v) for k, v in raw.items()}
        else:
            raise ModelFileError(f'{path}: expected a .npz or .pkl SMPL model file')
    except (OSError, pickle.UnpicklingError, EOFError, ValueError) as exc:
        if isinstance(exc, ModelFileError):
            raise
        raise ModelFileError(f'{path}: cannot read model file ({exc})') from exc
    missing = [k for k in SMPL_KEYS if k not in data]
    if missing:
        raise ModelFileError(f'{path}: not an SMPL-format file, missing {missing}')
    for key in SMPL_KEYS + ('posedirs',):
        if key in data:
            data[key] = np.asarray(data[key])
    return data


def smpl_regressors(num_vertices):
    """Keypoint regressors for an SMPL mesh (joints + SMPL vertex ids)."""
    if num_vertices != 6890:
        return {}
    regs = {}
    for fmt in ('body25', 'coco17'):
        names = kpfmt.FORMATS[fmt]
        vnames = [n for n in names if n in SMPL_VERTEX_IDS]
        jw = np.zeros((len(names), 24))
        vw = np.zeros((len(names), len(vnames)))
        for k, n in enumerate(names):
            if n in SMPL_JOINT_KEYPOINTS:
                jw[k, kpfmt.SMPL24.index(SMPL_JOINT_KEYPOINTS[n])] = 1.0
            else:
                vw[k, vnames.index(n)] = 1.0
        regs[fmt] = KeypointRegressor(jw, np.array([SMPL_VERTEX_IDS[n] for n in vnames]), vw)
    return regs


def _top_weights(rows, count):
    """Keep the ``count`` largest weights of each row, renormalized to sum to one."""
    out = np.zeros_like(rows)
    for k, row in enumerate(rows):
        keep = np.argsort(-row, kind='stable')[:count]
        out[k, keep] = row[keep]
        out[k] /= out[k].sum()
    return out


def embedded_regressors(data, vertices_per_keypoint=16):
    """Keypoint regressors of the embedded model (from Anny's COCO regressor).

    Each keypoint keeps its ``vertices_per_keypoint`` strongest vertices (about 0.1-1 mm
    from the full regressor), so the keypoint path skins ~280 vertices instead of ~1000.
    """
    coco = np.asarray(data['coco17_regressor'], dtype=np.float64)  # (17, V)
    if vertices_per_keypoint:
        coco = _top_weights(coco, vertices_per_keypoint)
    feet = dict(zip([str(n) for n in data['foot_vertex_names']],
                    data['foot_vertex_ids'].tolist()))
    nv = coco.shape[1]
    rows = {n: coco[kpfmt.COCO17.index(n)] for n in kpfmt.COCO17}
    rows['neck'] = 0.5 * (rows['left_shoulder'] + rows['right_shoulder'])
    rows['mid_hip'] = 0.5 * (rows['left_hip'] + rows['right_hip'])
    for name, vid in feet.items():
        rows[name] = np.zeros(nv)
        rows[name][vid] = 1.0
    regs = {}
    for fmt in ('body25', 'coco17'):
        dense = np.stack([rows[n] for n in kpfmt.FORMATS[fmt]])  # (K, V)
        ids = np.nonzero(np.any(dense != 0, axis=0))[0]
        regs[fmt] = KeypointRegressor(np.zeros((len(dense), 24)), ids, dense[:, ids])
    return regs


def load_body_model(path: Optional[str] = None, num_betas: int = 10) -> BodyModel:
    """Load a body model: the embedded one (path None) or a user-supplied SMPL file.

    Args:
        path: SMPL ``.npz``/``.pkl`` file, a folder holding ``SMPL_NEUTRAL.{pkl,npz}``, or
            None for the embedded model (also the ``MIRROR_POSE_MODEL`` environment variable).
    Returns:
        :class:`BodyModel`.
    """
    path = path or os.environ.get('MIRROR_POSE_MODEL') or None
    if path is None:
        with np.load(EMBEDDED_MODEL, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        return BodyModel(data, embedded_regressors(data), name=str(data['meta_name']),
                         source=str(EMBEDDED_MODEL), num_betas=num_betas)
    path = Path(path)
    if path.is_dir():
        for cand in ('SMPL_NEUTRAL.npz', 'SMPL_NEUTRAL.pkl',
                     'basicModel_neutral_lbs_10_207_0_v1.0.0.pkl'):
            if (path / cand).is_file():
                path = path / cand
                break
        else:
            raise ModelFileError(f'{path}: no SMPL_NEUTRAL.npz/.pkl in this folder')
    data = read_smpl_file(path)
    return BodyModel(data, smpl_regressors(len(data['v_template'])), name=path.stem,
                     source=str(path), num_betas=num_betas)
