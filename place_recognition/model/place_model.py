"""Trained models and their safe, versioned on-disk format.

A model is a folder `models/<name>/`:
* `model.json`, the manifest: format name and version, places, cue order and extractor parameters,
  kernel parameters (C, gamma), G-DAS weights and default tau per method, and training facts;
* `calibration` in the manifest (optional; models saved before it existed have none and load with
  novelty, reliable and temporal filtering reported as not calibrated): image-quality thresholds,
  novelty, reliable thresholds and the temporal filter's models (`place_recognition.calibration`);
* `<cue>.npz`, one per cue: the support vectors' features and places, dual coefficients, intercepts, the
  class pairs of the OaO machines, Dhat (in-sample) and Dhat (out-of-fold); optionally `support_weight`,
  how many training frames each support vector stands for (written by `training.incremental`);
* `history` in the manifest (optional; a model without it was trained once): one entry per run that made
  the model (the first training, then each `update`), with its frames and the support vectors per cue
  before and after reduction.
Arrays are loaded with `allow_pickle=False` and the manifest is plain JSON, so loading a model never
executes code. Loading checks the version, the type and range of every manifest field it uses, every
array's dtype, shape and invariants (finite values, ascending keys and indices, normalised histograms,
unit descriptors) and that all cues agree on the places, and fails with one `ModelError` line naming
the file and the problem; a file that is not a regular file (a FIFO would block) is never opened. Saving refuses to
replace an existing model unless asked to, and writes to a temporary folder first so a crash leaves no half model."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from place_recognition.cues.cue import CUE_NAMES, make_cue
from place_recognition.data.framesize import check_frame_size
from place_recognition.model.format import (
    FORMAT,
    MANIFEST,
    MAX_GAMMA,
    VERSION,
    ModelError,
    _array_problem,
    _check_training,
    _Checker,
    _shape_problem,
    _umask,
    check_model_out,
    content_identity,
)
from place_recognition.reliability.calibration import Calibration
from place_recognition.svm.multiclass import METHODS, CueSVM, check_method
from place_recognition.util import jsonio
from place_recognition.util.errors import one_line
from place_recognition.util.files import not_regular


@dataclass
class CueModel:
    """One cue of a model: its extractor, its SVMs and the features of its support vectors."""

    name: str
    config: dict
    svm: CueSVM
    support_bank: object            # HistogramBank or DescriptorBank of the support vectors
    dhat_oof: np.ndarray
    support_weight: np.ndarray | None = None   # training frames each support vector stands for (None: not stored)

    def __post_init__(self) -> None:
        self.cue = make_cue(self.name, self.config)
        # Fast layout of the support vectors for per-frame kernel rows, built once (not stored on disk).
        self.layout = self.cue.support_layout(self.support_bank)

    def decision(self, features: Sequence) -> tuple[np.ndarray, np.ndarray]:
        """(f_oaa, f_oao) for a list of this cue's features."""
        return self.svm.decision_function(self._kernel_rows(features))

    def _kernel_rows(self, features: Sequence) -> np.ndarray:
        """Kernel rows of features against the support vectors; one feature (a robot's frame) goes
        straight to the layout's row, many are packed into a bank first."""
        if len(features) == 1:
            return self.layout.kernel_row(features[0], self.svm.gamma)[None, :]
        return self.layout.kernel(self.cue.bank(features), self.svm.gamma)

    def decision_and_similarity(self, features: Sequence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f_oaa, f_oao, similarity): similarity = largest kernel value against the support vectors.

        It comes from the same kernel rows as the decision values (no extra kernel work) and is what the
        novelty score (`openset`) is built on.
        """
        k = self._kernel_rows(features)
        f_oaa, f_oao = self.svm.decision_function(k)
        similarity = k.max(axis=1) if k.shape[1] else np.zeros(k.shape[0])
        return f_oaa, f_oao, similarity

    def evaluate(self, feature, extract_ms: float = 0.0):
        """This cue's `cues.output.CueOutput` for one feature (classification timed here)."""
        from place_recognition.cues.output import CueOutput
        t0 = time.perf_counter()
        f_oaa, f_oao, similarity = self.decision_and_similarity([feature])
        classify_ms = 1000 * (time.perf_counter() - t0)
        return CueOutput(self.name, f_oaa[0], f_oao[0], bool(self.cue.is_empty(feature)), float(extract_ms),
                         classify_ms, similarity=float(similarity[0]))

    def dhat_for(self, method: str) -> np.ndarray | None:
        if method == 'moaa':
            return self.svm.dhat_
        if method == 'moaa-oof':
            return self.dhat_oof
        return None


@dataclass
class PlaceModel:
    """A trained place recogniser: places, ordered cues, G-DAS weights and default tau per method."""

    places: list[str]
    cues: list[CueModel]
    weights: dict[str, list[float]]
    tau: dict[str, float]
    default_method: str = 'moaa'
    training: dict = field(default_factory=dict)
    calibration: Calibration = field(default_factory=Calibration)   # quality, novelty, reliable, temporal
    identity: str = ''      # content hash of the model folder (set by load and save; '' for an unsaved model)
    history: list = field(default_factory=list)   # runs that made the model (`training.incremental`); [] = one training

    @property
    def cue_names(self) -> list[str]:
        return [c.name for c in self.cues]

    @property
    def frame_size(self) -> tuple[int, int] | None:
        """(width, height) of the training frames (`framesize`), None for a model saved before it was stored."""
        return check_frame_size(self.training.get('frame_size'))

    @property
    def methods_unusable(self) -> dict[str, str]:
        """Method -> why training found it unsound for this model (`training.methods_unusable`)."""
        return {str(k): str(v) for k, v in (self.training.get('methods_unusable') or {}).items()}

    def check_usable(self, method: str) -> str:
        """`method`, or a ModelError saying why training found it unsound for this model."""
        check_method(method)
        reason = self.methods_unusable.get(method)
        if reason:
            raise ModelError(f'method {method} is not usable with this model: {reason}')
        return method

    def cue(self, name: str) -> CueModel:
        for c in self.cues:
            if c.name == name:
                return c
        raise KeyError(name)

    # ------------------------------------------------------------------ saving
    def save(self, folder: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write the model folder; refuses to replace an existing one unless overwrite=True, and even
        then replaces only a model folder (see `check_model_out`)."""
        folder = Path(folder)
        check_model_out(folder, overwrite)
        if any(np.isnan(float(t)) for t in self.tau.values()):
            raise ModelError(f'{folder}: a tau is not a number (nothing was written)')
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f'.{folder.name}.', dir=folder.parent))
        try:
            # mkdtemp creates 0700; a model is shared like any file the user writes (umask applies).
            os.chmod(tmp, 0o777 & ~_umask())
            manifest = {
                'format': FORMAT, 'version': VERSION, 'places': list(self.places),
                'default_method': self.default_method,
                'weights': {m: [float(a) for a in w] for m, w in self.weights.items()},
                'tau': {m: float(t) for m, t in self.tau.items()},     # +inf is written as null
                'cues': [], 'training': self.training,
                'calibration': self.calibration.to_dict(),
            }
            if self.history:
                manifest['history'] = self.history
            for c in self.cues:
                arrays = c.support_bank.to_arrays('support_')
                arrays.update(coef=c.svm.coef_, intercept=c.svm.intercept_, pairs=c.svm.pairs_,
                              support_index=c.svm.support_, support_labels=c.svm.support_labels_,
                              dhat=c.svm.dhat_, dhat_oof=c.dhat_oof)
                if c.support_weight is not None:
                    arrays['support_weight'] = np.asarray(c.support_weight, np.float64)
                np.savez_compressed(tmp / f'{c.name}.npz', **arrays)
                manifest['cues'].append({
                    'name': c.name, 'kernel': c.cue.kernel_name, 'config': c.config, 'places': list(self.places),
                    'C': float(c.svm.C), 'gamma': float(c.svm.gamma), 'arrays': f'{c.name}.npz',
                    'n_support': int(len(c.svm.support_)),
                })
            (tmp / MANIFEST).write_text(jsonio.dumps(manifest, indent=2) + '\n')
            if folder.exists():
                shutil.rmtree(folder)
            os.replace(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self.identity = content_identity(folder)
        return folder

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, folder: str | os.PathLike) -> 'PlaceModel':
        """Read and check a model folder (no code is executed: JSON + npz without pickle).

        Every manifest field used after loading is checked for its type and range here, and every array
        for its dtype, shape and invariants (`_array_problem`), so a broken model fails in one ModelError
        line instead of a traceback, or wrong answers, later.
        """
        folder = Path(folder)
        path = folder / MANIFEST
        if not folder.is_dir():
            if folder.exists():
                hint = ' (give the folder that holds it)' if folder.name == MANIFEST else ''
                raise ModelError(f'{folder}: is a file, not a model folder{hint}')
            raise ModelError(f'{folder}: no such model folder')
        problem = not_regular(path)
        if problem == 'missing':
            raise ModelError(f'{path}: missing (not a place_recognition model folder)')
        if problem:
            raise ModelError(f'{path}: {problem} (refusing to open it)')
        try:
            manifest = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ModelError(f'{path}: not valid JSON ({e})') from None
        if not isinstance(manifest, dict) or manifest.get('format') != FORMAT:
            raise ModelError(f'{path}: not a place_recognition model (format field is {manifest.get("format")!r})'
                             if isinstance(manifest, dict) else f'{path}: not a place_recognition model')
        if manifest.get('version') != VERSION:
            raise ModelError(f'{path}: model version {manifest.get("version")!r} is not supported '
                             f'(this build reads version {VERSION})')
        check = _Checker(path)
        places = check.strings(check.get(manifest, 'places'), 'places')
        weights = {m: [check.number(a, f'weights.{m}') for a in check.array(w, f'weights.{m}')]
                   for m, w in check.mapping(check.get(manifest, 'weights'), 'weights').items()}
        tau = {m: float('inf') if t is None else check.number(t, f'tau.{m}')
               for m, t in check.mapping(check.get(manifest, 'tau'), 'tau').items()}
        default_method = check.get(manifest, 'default_method')
        if default_method not in METHODS:
            raise ModelError(f"{path}: default_method must be one of {', '.join(METHODS)}, got {default_method!r}")
        cue_entries = check.array(check.get(manifest, 'cues'), 'cues')
        training = check.mapping(manifest.get('training', {}), 'training')
        _check_training(check, training)
        if len(places) < 2 or len(set(places)) != len(places):
            raise ModelError(f'{path}: needs at least two distinct places, got {places}')
        if not cue_entries:
            raise ModelError(f'{path}: lists no cues')
        entries = [cls._cue_entry(check, i, entry, places) for i, entry in enumerate(cue_entries)]
        cues = [cls._load_cue(folder, path, entry, places) for entry in entries]
        names = [e['name'] for e in entries]
        if len(set(names)) != len(names):
            raise ModelError(f'{path}: a cue is listed twice ({names})')
        for m in METHODS:
            if m not in weights or m not in tau:
                raise ModelError(f'{path}: no G-DAS weights or tau for method {m!r}')
            if np.isnan(tau[m]):
                raise ModelError(f'{path}: tau of method {m!r} is not a number')
            if len(weights[m]) != len(entries) or any(not np.isfinite(a) or a <= 0 for a in weights[m]):
                raise ModelError(f'{path}: method {m!r} needs {len(entries)} positive weights, got {weights[m]}')
        try:
            check_frame_size(training.get('frame_size'))
            calibration = Calibration.from_dict(manifest.get('calibration'), places, names)
        except (ValueError, TypeError, AttributeError, KeyError, OverflowError) as e:   # wrong types too
            raise ModelError(f'{path}: malformed calibration ({one_line(e)})') from None
        history = check.array(manifest.get('history', []), 'history')
        for i, entry in enumerate(history):
            check.mapping(entry, f'history[{i}]')
        unusable = {str(k): str(v) for k, v in training.get('methods_unusable', {}).items()}
        if default_method in unusable:
            raise ModelError(f'{path}: the default method {default_method} is marked not usable '
                             f'({unusable[default_method]})')
        return cls(places, cues, weights, tau, default_method, training, calibration,
                   identity=content_identity(folder), history=history)

    @staticmethod
    def _cue_entry(check: '_Checker', i: int, entry, places: list[str]) -> dict:
        """Cue entry i of the manifest, every field checked: name, config, C, gamma, arrays, places."""
        where = f'cues[{i}]'
        entry = check.mapping(entry, where)
        name = check.get(entry, 'name', where)
        if name not in CUE_NAMES:
            raise ModelError(f'{check.path}: unknown cue {name!r}')
        out = {'name': name, 'config': check.mapping(check.get(entry, 'config', where), f'{where}.config')}
        for key, top in (('C', np.inf), ('gamma', MAX_GAMMA)):   # NaN, inf, 0 or < 0 give wrong answers
            value = check.number(check.get(entry, key, where), f'{name} {key}')
            if not (np.isfinite(value) and 0 < value <= top):
                bound = f'a finite {key} > 0' + (f' and <= {top:g}' if np.isfinite(top) else '')
                raise ModelError(f'{check.path}: cue {name!r} needs {bound}, got {value!r}')
            out[key] = value
        arrays = check.get(entry, 'arrays', where)
        if not isinstance(arrays, str) or Path(arrays).name != arrays or arrays in ('', '.', '..'):
            raise ModelError(f'{check.path}: cue {name!r} arrays must be a file in the model folder')
        out['arrays'] = arrays
        cue_places = check.strings(entry.get('places', places), f'{where}.places')
        if cue_places != places:
            raise ModelError(f'{check.path}: cue {name!r} was trained on places {cue_places}, '
                             f'the model on {places}')
        n_support = entry.get('n_support')
        if n_support is not None and (isinstance(n_support, bool) or not isinstance(n_support, int) or n_support < 0):
            raise ModelError(f'{check.path}: cue {name!r} n_support must be a whole number, got {n_support!r}')
        out['n_support'] = n_support
        return out

    @staticmethod
    def _load_cue(folder: Path, manifest_path: Path, entry: dict, places: list[str]) -> CueModel:
        name, config = entry['name'], entry['config']
        npz = folder / entry['arrays']
        problem = not_regular(npz)
        if problem:
            raise ModelError(f'{npz}: {problem}' + ('' if problem == 'missing' else ' (refusing to open it)'))
        try:
            cue = make_cue(name, config)
        except (TypeError, ValueError) as e:
            raise ModelError(f'{manifest_path}: bad {name} configuration ({one_line(e)})') from None
        try:
            with np.load(npz, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise ModelError(f'{npz}: missing') from None
        except Exception as e:   # zipfile/format errors, object arrays refused without pickle, ...
            raise ModelError(f'{npz}: unreadable ({type(e).__name__}: {one_line(e)})') from None
        problem = _array_problem(arrays)
        if problem:
            raise ModelError(f'{npz}: {problem}')
        try:
            bank = cue.bank_type.from_arrays(arrays, 'support_')
        except KeyError as e:
            raise ModelError(f'{npz}: missing array {e}') from None
        coef, intercept = np.asarray(arrays['coef'], np.float64), np.asarray(arrays['intercept'], np.float64)
        pairs, support = np.asarray(arrays['pairs'], np.int64), np.asarray(arrays['support_index'], np.int64)
        support_labels = np.asarray(arrays['support_labels'], np.int64)
        dhat, dhat_oof = np.asarray(arrays['dhat'], np.float64), np.asarray(arrays['dhat_oof'], np.float64)
        m = len(places)
        p = m * (m - 1) // 2
        problem = bank.validate() or cue.support_problem(bank)
        if problem is None:
            problem = _shape_problem(coef, intercept, pairs, support, dhat, dhat_oof, len(bank), m, p)
        if problem is None and (support_labels.shape != support.shape or np.any(support_labels < 0)
                                or np.any(support_labels >= m)):
            problem = f'support_labels must hold one place index in 0..{m - 1} per support vector'
        weight = arrays.get('support_weight')
        if problem is None and weight is not None and (weight.shape != support.shape or not np.all(np.isfinite(weight))
                                                       or np.any(weight <= 0)):
            problem = 'support_weight must hold one finite weight > 0 per support vector'
        if problem is None and entry['n_support'] is not None and entry['n_support'] != len(bank):
            problem = f"{len(bank)} support vectors, but the manifest says {entry['n_support']}"
        if problem:
            raise ModelError(f'{npz}: {problem}')
        svm = CueSVM(C=entry['C'], gamma=entry['gamma'])
        svm.n_classes_, svm.pairs_, svm.support_ = m, pairs, support
        svm.coef_, svm.intercept_, svm.dhat_ = coef, intercept, dhat
        svm.support_labels_ = support_labels
        return CueModel(name, config, svm, bank, dhat_oof,
                        None if weight is None else np.asarray(weight, np.float64))
