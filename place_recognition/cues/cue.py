"""The two cues behind one small interface (`Cue`): extract a feature, pack features, compare packs.

Training, the model file and evaluation only talk to this interface, so a new cue is one class here that
satisfies `Cue` (checked with `isinstance(obj, Cue)`), registered in `make_cue`.
"""
from __future__ import annotations

from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np

from place_recognition.cues import compiled
from place_recognition.cues.chi2 import Chi2CountLayout, Chi2Distances, Chi2Layout, HistogramBank
from place_recognition.cues.crfh import CRFH
from place_recognition.cues.match import DescriptorBank, MatchLayout, MatchSimilarities
from place_recognition.cues.sift import SIFT

CUE_NAMES = ('crfh', 'sift')


@runtime_checkable
class Cue(Protocol):
    """What training, the model file and the cascade need from a cue."""

    name: str            # the cue's name in model files and messages ('crfh', 'sift')
    kernel_name: str     # the kernel its SVMs use ('chi2', 'match')
    bank_type: type      # the packed form of many features (`bank`), as stored in the model's .npz

    def extract(self, image: np.ndarray) -> Any:
        """The feature of one BGR or grey uint8 frame."""

    def bank(self, features: Sequence) -> Any:
        """Many features packed for the kernels (one array set, no Python objects per feature)."""

    def pairwise(self, a: Any, b: Any | None = None, workers: int = 1) -> Any:
        """Kernel inputs between two banks (or within one): `.kernel(gamma)` gives the Gram matrix."""

    def support_layout(self, bank: Any) -> Any:
        """Support features laid out for fast kernel rows: `.kernel(queries, gamma)`."""

    def is_empty(self, feature: Any) -> bool:
        """Whether a feature holds nothing (e.g. no interest points): the cue then abstains."""

    def support_problem(self, bank: Any) -> str | None:
        """Why a loaded bank cannot hold this cue's features (None if it can)."""

    def config(self) -> dict:
        """The extractor's parameters, as stored in the model file."""


class CRFHCue:
    """Global cue: CRFH histogram, chi-square kernel."""

    name = 'crfh'
    kernel_name = 'chi2'
    bank_type = HistogramBank

    def __init__(self, **config: Any):
        self.extractor = CRFH(**config)

    def extract(self, image: np.ndarray):
        return self.extractor.extract(image)

    def bank(self, features: Sequence) -> HistogramBank:
        return HistogramBank.from_histograms(features)

    @staticmethod
    def pairwise(a: HistogramBank, b: HistogramBank | None = None, workers: int = 1) -> Chi2Distances:
        return Chi2Distances.compute(a, b, workers)

    @staticmethod
    def support_layout(bank: HistogramBank) -> Chi2CountLayout | Chi2Layout:
        """Support histograms laid out by bin for fast kernel rows, `.kernel(queries, gamma)`: 8-bit counts
        with the compiled row where numba is available, float32 reciprocals otherwise."""
        return Chi2CountLayout(bank) if compiled.AVAILABLE else Chi2Layout(bank, np.float32)

    @staticmethod
    def is_empty(feature) -> bool:
        return len(feature.keys) == 0

    @staticmethod
    def support_problem(bank: HistogramBank) -> str | None:
        """Why a loaded bank cannot hold CRFH histograms (None if it can): each one counts at least one
        pixel and is normalised to 1, which the chi-square kernel's |x|_1 + |y|_1 terms assume."""
        lengths = bank.lengths
        if np.any(lengths == 0):
            return f'support histogram {int(np.argmax(lengths == 0))} is empty (a CRFH counts at least one pixel)'
        off = np.abs(bank.masses() - 1.0) > 1e-6
        if np.any(off):
            return (f'support histogram {int(np.argmax(off))} is not normalised (its values sum to '
                    f'{bank.masses()[off][0]:.6g})')
        return None

    def config(self) -> dict:
        return self.extractor.config()


class SIFTCue:
    """Local cue: Harris-Laplace + SIFT descriptors, match kernel."""

    name = 'sift'
    kernel_name = 'match'
    bank_type = DescriptorBank

    def __init__(self, **config: Any):
        self.extractor = SIFT(**config)

    def extract(self, image: np.ndarray) -> np.ndarray:
        return self.extractor.extract(image)

    def bank(self, features: Sequence[np.ndarray]) -> DescriptorBank:
        return DescriptorBank.from_sets(features)

    @staticmethod
    def pairwise(a: DescriptorBank, b: DescriptorBank | None = None, workers: int = 1) -> MatchSimilarities:
        return MatchSimilarities.compute(a, b, workers)

    @staticmethod
    def support_layout(bank: DescriptorBank) -> MatchLayout:
        """Support descriptors laid out for fast kernel rows: `.kernel(queries, gamma)`."""
        return MatchLayout(bank)

    @staticmethod
    def is_empty(feature: np.ndarray) -> bool:
        return len(feature) == 0

    @staticmethod
    def support_problem(bank: DescriptorBank) -> str | None:
        """Why a loaded bank cannot hold SIFT descriptors (None if it can): the match kernel's
        |a - b|^2 = 2 - 2 a.b needs unit rows (`sift.l2_normalise`; an all-zero row stays zero)."""
        d = bank.descriptors
        norms = np.sqrt(np.einsum('ij,ij->i', d, d, dtype=np.float64))     # no float64 copy of the bank
        bad = (np.abs(norms - 1.0) > 1e-3) & (norms != 0)
        if np.any(bad):
            return f'support descriptor {int(np.argmax(bad))} does not have unit length (norm {norms[bad][0]:.6g})'
        return None

    def config(self) -> dict:
        return self.extractor.config()


def make_cue(name: str, config: dict | None = None) -> Cue:
    """The cue called `name` ('crfh' or 'sift') with its extractor parameters."""
    cues = {'crfh': CRFHCue, 'sift': SIFTCue}
    if name not in cues:
        raise ValueError(f"unknown cue {name!r} (expected one of {', '.join(CUE_NAMES)})")
    return cues[name](**(config or {}))


def parse_cues(text: str | Sequence[str]) -> list[str]:
    """'crfh,sift' (or a sequence of names) -> ['crfh', 'sift'], validated, order kept (the cascade's order),
    no repeats."""
    names = [t.strip() for t in text.split(',') if t.strip()] if isinstance(text, str) else list(text)
    if not names:
        raise ValueError('no cues given (expected e.g. crfh,sift)')
    for n in names:
        if n not in CUE_NAMES:
            raise ValueError(f"unknown cue {n!r} (expected one of {', '.join(CUE_NAMES)})")
    if len(set(names)) != len(names):
        raise ValueError(f'cue listed twice in {text!r}')
    return names
