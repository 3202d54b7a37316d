"""Trained models and their safe, versioned on-disk format.

A model is a folder `models/<name>/`:
* `model.json`, the manifest: format name and version, places, cue order and extractor parameters,
  kernel parameters (C, gamma), G-DAS weights and default tau per method, and training facts;
* `<cue>.npz`, one per cue: the support vectors' features and places, dual coefficients, intercepts, the
  class pairs of the OaO machines, Dhat (in-sample) and Dhat (out-of-fold).
Arrays are loaded with `allow_pickle=False` and the manifest is plain JSON, so loading a model never
executes code. Loading checks the version, every shape and that all cues agree on the places, and
fails with one `ModelError` line naming the file and the problem. Saving refuses to replace an
existing model unless asked to, and writes to a temporary folder first so a crash leaves no half model.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .cues.cue import CUE_NAMES, make_cue
from .multiclass import METHODS, CueSVM, check_method, class_pairs

FORMAT = 'place_recognition.model'
VERSION = 1
MANIFEST = 'model.json'


class ModelError(ValueError):
    """A model folder that cannot be used: the message names the file and the problem."""


@dataclass
class CueModel:
    """One cue of a model: its extractor, its SVMs and the features of its support vectors."""

    name: str
    config: dict
    svm: CueSVM
    support_bank: object            # HistogramBank or DescriptorBank of the support vectors
    dhat_oof: np.ndarray

    def __post_init__(self) -> None:
        self.cue = make_cue(self.name, self.config)
        # Fast layout of the support vectors for per-frame kernel rows, built once (not stored on disk).
        self.layout = self.cue.support_layout(self.support_bank)

    def decision(self, features: Sequence) -> tuple[np.ndarray, np.ndarray]:
        """(f_oaa, f_oao) for a list of this cue's features."""
        return self.decision_bank(self.cue.bank(features))

    def decision_bank(self, bank) -> tuple[np.ndarray, np.ndarray]:
        """(f_oaa, f_oao) for a packed bank of features: kernel rows against the support vectors, then the SVMs."""
        return self.svm.decision_function(self.layout.kernel(bank, self.svm.gamma))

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
    default_method: str = 'moaa-oof'
    training: dict = field(default_factory=dict)

    @property
    def cue_names(self) -> list[str]:
        return [c.name for c in self.cues]

    def cue(self, name: str) -> CueModel:
        for c in self.cues:
            if c.name == name:
                return c
        raise KeyError(name)

    # ------------------------------------------------------------------ saving
    def save(self, folder: str | os.PathLike, overwrite: bool = False) -> Path:
        """Write the model folder; refuses to replace an existing one unless overwrite=True."""
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise ModelError(f'{folder}: exists and is not a folder; choose another --out')
        if folder.exists() and any(folder.iterdir()) and not overwrite:
            raise ModelError(f'{folder}: already exists; remove it or choose another --out (nothing was written)')
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f'.{folder.name}.', dir=folder.parent))
        try:
            manifest = {
                'format': FORMAT, 'version': VERSION, 'places': list(self.places),
                'default_method': self.default_method,
                'weights': {m: [float(a) for a in w] for m, w in self.weights.items()},
                'tau': {m: float(t) for m, t in self.tau.items()},
                'cues': [], 'training': self.training,
            }
            for c in self.cues:
                arrays = c.support_bank.to_arrays('support_')
                arrays.update(coef=c.svm.coef_, intercept=c.svm.intercept_, pairs=c.svm.pairs_,
                              support_index=c.svm.support_, support_labels=c.svm.support_labels_,
                              dhat=c.svm.dhat_, dhat_oof=c.dhat_oof)
                np.savez_compressed(tmp / f'{c.name}.npz', **arrays)
                manifest['cues'].append({
                    'name': c.name, 'kernel': c.cue.kernel_name, 'config': c.config, 'places': list(self.places),
                    'C': float(c.svm.C), 'gamma': float(c.svm.gamma), 'arrays': f'{c.name}.npz',
                    'n_support': int(len(c.svm.support_)),
                })
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=False) + '\n')
            if folder.exists():
                shutil.rmtree(folder)
            os.replace(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return folder

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, folder: str | os.PathLike) -> 'PlaceModel':
        """Read and check a model folder (no code is executed: JSON + npz without pickle)."""
        folder = Path(folder)
        path = folder / MANIFEST
        if not folder.is_dir():
            raise ModelError(f'{folder}: no such model folder')
        if not path.is_file():
            raise ModelError(f'{path}: missing (not a place_recognition model folder)')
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
        try:
            places = [str(p) for p in manifest['places']]
            weights = {str(m): [float(a) for a in w] for m, w in manifest['weights'].items()}
            tau = {str(m): float(t) for m, t in manifest['tau'].items()}
            default_method = check_method(manifest['default_method'])
            cue_entries = list(manifest['cues'])
            training = dict(manifest.get('training', {}))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ModelError(f'{path}: malformed manifest ({type(e).__name__}: {e})') from None
        if len(places) < 2 or len(set(places)) != len(places):
            raise ModelError(f'{path}: needs at least two distinct places, got {places}')
        if not cue_entries:
            raise ModelError(f'{path}: lists no cues')
        cues = [cls._load_cue(folder, path, entry, places) for entry in cue_entries]
        names = [c.name for c in cues]
        if len(set(names)) != len(names):
            raise ModelError(f'{path}: a cue is listed twice ({names})')
        for m in METHODS:
            if m not in weights or m not in tau:
                raise ModelError(f'{path}: no G-DAS weights or tau for method {m!r}')
            if np.isnan(tau[m]):
                raise ModelError(f'{path}: tau of method {m!r} is not a number')
            if len(weights[m]) != len(cues) or any(not np.isfinite(a) or a <= 0 for a in weights[m]):
                raise ModelError(f'{path}: method {m!r} needs {len(cues)} positive weights, got {weights[m]}')
        return cls(places, cues, weights, tau, default_method, training)

    @staticmethod
    def _load_cue(folder: Path, manifest_path: Path, entry: dict, places: list[str]) -> CueModel:
        try:
            name = str(entry['name'])
            config = dict(entry['config'])
            C, gamma = float(entry['C']), float(entry['gamma'])
            arrays_name = str(entry['arrays'])
            cue_places = [str(p) for p in entry.get('places', places)]
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ModelError(f'{manifest_path}: malformed cue entry ({type(e).__name__}: {e})') from None
        if name not in CUE_NAMES:
            raise ModelError(f'{manifest_path}: unknown cue {name!r}')
        if cue_places != places:
            raise ModelError(f'{manifest_path}: cue {name!r} was trained on places {cue_places}, '
                             f'the model on {places}')
        if Path(arrays_name).name != arrays_name:
            raise ModelError(f'{manifest_path}: cue {name!r} arrays must be a file in the model folder')
        npz = folder / arrays_name
        try:
            with np.load(npz, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except FileNotFoundError:
            raise ModelError(f'{npz}: missing') from None
        except Exception as e:   # zipfile/format errors, object arrays refused without pickle, ...
            raise ModelError(f'{npz}: unreadable ({type(e).__name__}: {e})') from None
        try:
            cue = make_cue(name, config)
        except (TypeError, ValueError) as e:
            raise ModelError(f'{manifest_path}: bad {name} configuration ({e})') from None
        try:
            bank = cue.bank_type.from_arrays(arrays, 'support_')
            coef, intercept = np.asarray(arrays['coef'], np.float64), np.asarray(arrays['intercept'], np.float64)
            pairs, support = np.asarray(arrays['pairs'], np.int64), np.asarray(arrays['support_index'], np.int64)
            support_labels = np.asarray(arrays['support_labels'], np.int64)
            dhat, dhat_oof = np.asarray(arrays['dhat'], np.float64), np.asarray(arrays['dhat_oof'], np.float64)
        except KeyError as e:
            raise ModelError(f'{npz}: missing array {e}') from None
        except (TypeError, ValueError) as e:
            raise ModelError(f'{npz}: arrays of the wrong type ({e})') from None
        m = len(places)
        p = m * (m - 1) // 2
        problem = bank.validate()
        if problem is None:
            problem = _shape_problem(coef, intercept, pairs, support, dhat, dhat_oof, len(bank), m, p)
        if problem is None and (support_labels.shape != support.shape or np.any(support_labels < 0)
                                or np.any(support_labels >= m)):
            problem = f'support_labels must hold one place index in 0..{m - 1} per support vector'
        if problem:
            raise ModelError(f'{npz}: {problem}')
        svm = CueSVM(C=C, gamma=gamma)
        svm.n_classes_, svm.pairs_, svm.support_ = m, pairs, support
        svm.coef_, svm.intercept_, svm.dhat_ = coef, intercept, dhat
        svm.support_labels_ = support_labels
        return CueModel(name, config, svm, bank, dhat_oof)


def _shape_problem(coef, intercept, pairs, support, dhat, dhat_oof, n_bank, m, p) -> str | None:
    if coef.ndim != 2 or coef.shape != (n_bank, m + p):
        return f'coef has shape {coef.shape}, expected ({n_bank}, {m + p}) for {n_bank} support vectors and {m} places'
    if intercept.shape != (m + p,):
        return f'intercept has shape {intercept.shape}, expected ({m + p},)'
    if pairs.shape != (p, 2) or not np.array_equal(pairs, class_pairs(m)):
        return f'pairs do not list the {p} place pairs of {m} places'
    if support.shape != (n_bank,):
        return f'support_index has shape {support.shape}, expected ({n_bank},)'
    for label, arr in (('dhat', dhat), ('dhat_oof', dhat_oof)):
        if arr.shape != (m,):
            return f'{label} has shape {arr.shape}, expected ({m},)'
    for label, arr in (('coef', coef), ('intercept', intercept), ('dhat', dhat), ('dhat_oof', dhat_oof)):
        if not np.all(np.isfinite(arr)):
            return f'{label} holds non-finite values'
    return None
