"""The model file format's checks: every field read is checked, nothing executes code, and a model folder is replaced
only when it is one."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from place_recognition.svm.multiclass import METHODS, class_pairs

FORMAT = 'place_recognition.model'


VERSION = 1


MANIFEST = 'model.json'


# Largest kernel gamma a model may hold. Cross-validation's grids end at 8 (match kernel) and 8 / mean
# distance (chi-square); far beyond them, exp(-gamma d) is 0 for any two different frames and the float
# round-off of a distance (about -1e-7 for identical SIFT descriptors in float32) overflows the exponent.
MAX_GAMMA = 1e6


class ModelError(ValueError):
    """A model folder that cannot be used: the message names the file and the problem."""


def check_model_out(folder: str | os.PathLike, overwrite: bool) -> None:
    """Refuse (ModelError, nothing written) a model output folder that would replace something the user saved.

    An empty or missing folder is fine. An existing one is replaced only with `overwrite`, and only when
    it is a model folder `save` made: it holds this format's model.json and nothing but it and `.npz`
    arrays. So `--out .`, a data set's folder or a folder with the user's own files is never emptied,
    and neither is a symbolic link (its target may be anything).
    """
    folder = Path(folder)
    if folder.is_symlink():
        raise ModelError(f'{folder}: is a symbolic link; give the folder itself (nothing was written)')
    if not folder.exists():
        return
    if not folder.is_dir():
        raise ModelError(f'{folder}: exists and is not a folder (nothing was written)')
    resolved, cwd = folder.resolve(), Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise ModelError(f'{folder}: is the current folder or one above it; choose a new folder for the model '
                         '(nothing was written)')
    entries = list(folder.iterdir())
    if not entries:
        return
    if not overwrite:
        raise ModelError(f'{folder}: already exists; remove it, choose another folder, or pass --overwrite '
                         '(nothing was written)')
    try:
        manifest = json.loads((folder / MANIFEST).read_text()) if (folder / MANIFEST).is_file() else None
    except (OSError, UnicodeDecodeError, ValueError):
        manifest = None
    foreign = [e.name for e in entries
               if not (e.is_file() and not e.is_symlink() and (e.name == MANIFEST or e.suffix == '.npz'))]
    if not isinstance(manifest, dict) or manifest.get('format') != FORMAT or foreign:
        what = f'it holds {foreign[0]!r}' if foreign else f'no {FORMAT} {MANIFEST}'
        raise ModelError(f'{folder}: is not a model folder ({what}); --overwrite replaces only a model folder, '
                         'so nothing was written')


class _Checker:
    """Typed access to manifest fields: each wrong type is one ModelError line naming the file and field."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, what: str, expected: str, value) -> ModelError:
        shown = repr(value) if len(repr(value)) <= 60 else f'{type(value).__name__} {repr(value)[:50]}...'
        return ModelError(f'{self.path}: malformed manifest: {what} must be {expected}, got {shown}')

    def get(self, d: dict, key: str, where: str = ''):
        if key not in d:
            raise ModelError(f'{self.path}: malformed manifest: {where + "." if where else ""}{key} is missing')
        return d[key]

    def mapping(self, value, what: str) -> dict:
        """A JSON object with string keys."""
        if not isinstance(value, dict):
            raise self.fail(what, 'an object', value)
        return value

    def array(self, value, what: str) -> list:
        if not isinstance(value, list):
            raise self.fail(what, 'a list', value)
        return value

    def strings(self, value, what: str) -> list[str]:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(what, 'a list of strings', value)
        return list(value)

    def number(self, value, what: str) -> float:
        """A JSON number (not a string or a boolean) as a float."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(what, 'a number', value)
        return float(value)


def _check_training(check: _Checker, training: dict) -> None:
    """The training facts read after loading: `methods_unusable` (method -> reason) and `frame_digests`
    (the training frames' `dataset.image_digest`, which evaluations compare test frames with)."""
    unusable = check.mapping(training.get('methods_unusable', {}), 'training.methods_unusable')
    for method, reason in unusable.items():
        if method not in METHODS or not isinstance(reason, str) or not reason:
            raise check.fail('training.methods_unusable', f'an object of method ({", ".join(METHODS)}) -> reason',
                             unusable)
    digests = training.get('frame_digests', [])
    if not isinstance(digests, list) or not all(isinstance(d, str) for d in digests):
        raise check.fail('training.frame_digests', 'a list of strings', digests)


# dtype kind each stored array must have: integer ('iu') for keys, offsets and indices, float ('f') for
# values (an integer or boolean array cast to float64 would hide a wrong file; float keys would be truncated).
_ARRAY_KINDS = {'coef': 'f', 'intercept': 'f', 'dhat': 'f', 'dhat_oof': 'f', 'pairs': 'iu', 'support_index': 'iu',
                'support_labels': 'iu', 'support_keys': 'iu', 'support_offsets': 'iu', 'support_values': 'f',
                'support_descriptors': 'f', 'support_weight': 'f'}


def _array_problem(arrays: dict) -> str | None:
    """Why the stored arrays of a cue are missing or of the wrong dtype (None when they are fine)."""
    for name in ('coef', 'intercept', 'pairs', 'support_index', 'support_labels', 'dhat', 'dhat_oof'):
        if name not in arrays:
            return f"missing array '{name}'"
    for name, kinds in _ARRAY_KINDS.items():
        if name in arrays and arrays[name].dtype.kind not in kinds:
            what = 'integers' if kinds == 'iu' else 'floating-point numbers'
            return f'{name} must hold {what}, got dtype {arrays[name].dtype}'
    return None


def content_identity(folder: str | os.PathLike) -> str:
    """'sha256:<16 hex digits>' over the names and bytes of the model's files (manifest and arrays).

    Two processes that loaded the same model agree on it without sharing a file system (the ROS
    nodes compare it before trusting each other's scores); any retrained or edited model differs.
    """
    folder = Path(folder)
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith('.')):
        digest.update(path.name.encode() + b'\0')
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return 'sha256:' + digest.hexdigest()[:16]


def _umask() -> int:
    """The process umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _shape_problem(coef, intercept, pairs, support, dhat, dhat_oof, n_bank, m, p) -> str | None:
    if coef.ndim != 2 or coef.shape != (n_bank, m + p):
        return f'coef has shape {coef.shape}, expected ({n_bank}, {m + p}) for {n_bank} support vectors and {m} places'
    if intercept.shape != (m + p,):
        return f'intercept has shape {intercept.shape}, expected ({m + p},)'
    if pairs.shape != (p, 2) or not np.array_equal(pairs, class_pairs(m)):
        return f'pairs do not list the {p} place pairs of {m} places'
    if support.shape != (n_bank,):
        return f'support_index has shape {support.shape}, expected ({n_bank},)'
    if n_bank and (support[0] < 0 or np.any(np.diff(support) <= 0)):
        return 'support_index must hold strictly ascending training frame indices >= 0'
    for label, arr in (('dhat', dhat), ('dhat_oof', dhat_oof)):
        if arr.shape != (m,):
            return f'{label} has shape {arr.shape}, expected ({m},)'
    for label, arr in (('coef', coef), ('intercept', intercept), ('dhat', dhat), ('dhat_oof', dhat_oof)):
        if not np.all(np.isfinite(arr)):
            return f'{label} holds non-finite values'
    return None
