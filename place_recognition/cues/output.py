"""What a cue hands the cascade for one frame: its machines' values and its cost."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from place_recognition.data.quality import ImageQuality


@dataclass
class CueTiming:
    extract_ms: float
    classify_ms: float


@dataclass
class CueOutput:
    """One cue's evaluation of one frame: the discriminant value of every machine, and its cost.

    This is all the cascade needs from a cue, so a cue can be evaluated elsewhere (the ROS SIFT node)
    and its output sent back as `to_dict()` and rebuilt with `from_dict()`.
    """

    cue: str
    f_oaa: np.ndarray            # (M,) one-against-all machines
    f_oao: np.ndarray            # (M(M-1)/2,) one-against-one machines, pairs in lexicographic order
    empty: bool = False          # the feature was empty (e.g. no interest points)
    extract_ms: float = 0.0
    classify_ms: float = 0.0
    similarity: float | None = None   # largest kernel value against the support vectors (novelty)
    quality: dict | None = None       # image statistics (`quality.ImageQuality.to_dict`), first cue only

    def to_dict(self) -> dict:
        """JSON-able form (floats as Python floats; exact in JSON's double precision)."""
        return {'cue': self.cue, 'f_oaa': [float(v) for v in self.f_oaa], 'f_oao': [float(v) for v in self.f_oao],
                'empty': bool(self.empty), 'extract_ms': float(self.extract_ms),
                'classify_ms': float(self.classify_ms),
                'similarity': None if self.similarity is None else float(self.similarity),
                'quality': None if self.quality is None else dict(self.quality)}

    @classmethod
    def from_dict(cls, d: dict, n_places: int) -> 'CueOutput':
        """Rebuild and check a `to_dict()` document for a model of `n_places` places (ValueError if wrong)."""
        try:
            f_oaa = np.asarray(d['f_oaa'], np.float64).reshape(-1)
            f_oao = np.asarray(d['f_oao'], np.float64).reshape(-1)
            similarity = d.get('similarity')
            out = cls(str(d['cue']), f_oaa, f_oao, bool(d.get('empty', False)),
                      float(d.get('extract_ms', 0.0)), float(d.get('classify_ms', 0.0)),
                      None if similarity is None else float(similarity))
            if d.get('quality') is not None:
                out.quality = ImageQuality.from_dict(d['quality']).to_dict()
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ValueError(f'malformed cue output ({type(e).__name__}: {e})') from None
        if out.similarity is not None and not (np.isfinite(out.similarity) and out.similarity >= 0):
            raise ValueError(f'cue output similarity must be a finite number >= 0, got {out.similarity}')
        pairs = n_places * (n_places - 1) // 2
        if out.f_oaa.shape != (n_places,) or out.f_oao.shape != (pairs,):
            raise ValueError(f'cue output has {out.f_oaa.size} + {out.f_oao.size} machine values, '
                             f'expected {n_places} + {pairs} for {n_places} places')
        if not (np.all(np.isfinite(out.f_oaa)) and np.all(np.isfinite(out.f_oao))):
            raise ValueError('cue output holds non-finite machine values')
        return out
