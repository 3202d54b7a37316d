"""`place_node`'s parameters: the ones read at startup (`model` settable at run time too) and the three settable at
run time (with descriptors)."""
from __future__ import annotations

from place_recognition.nodes.common import ParameterSpec, max_image_pixels_spec
from place_recognition.svm.multiclass import METHODS


def startup_specs() -> list[ParameterSpec]:
    """The parameters read at startup (all read-only but `model`), in the order they are declared."""
    return [
        ParameterSpec('model', '', 'model folder (model.json + npz); empty: the bundled '
                                   'share/place_recognition/models/default; settable at run time: the new model '
                                   'loads beside the old one, which decides until it is in (~/reload loads the '
                                   'folder again)', read_only=False),
        ParameterSpec('method', '', f"multi-class method, one of {', '.join(METHODS)}; empty: the model's default"),
        ParameterSpec('compressed', False, 'subscribe to sensor_msgs/CompressedImage on image/compressed instead of '
                                           'Image on image'),
        ParameterSpec('queue_size', 2, 'frames waiting for CRFH; when full the oldest is dropped and counted',
                      low=1, high=100),
        ParameterSpec('max_pending_sift', 8, 'SIFT requests in flight; beyond it an unsure frame is decided by CRFH, '
                                             'flagged sift: overloaded', low=1, high=1000),
        ParameterSpec('sift_absent_after', 3, 'SIFT timeouts in a row after which the SIFT node counts as absent: '
                                              'unsure frames are then decided by CRFH at once, flagged sift: absent, '
                                              'until it answers again', low=1, high=1000),
        ParameterSpec('sift_probe_period', 2.0, 'seconds between the requests that probe an absent SIFT node (the '
                                                'probed frame is decided without waiting for it)', low=0.1, high=600.0),
        ParameterSpec('debug_image', False, 'publish ~/debug_image (the frame with the decision and ranking bars)'),
        max_image_pixels_spec(),
    ]


def runtime_specs(tau: float, gate: float | None) -> dict[str, ParameterSpec]:
    """tau, sift_timeout and temporal_gate, their defaults the model's `tau` and `gate` for the method."""
    return {spec.name: spec for spec in (
        ParameterSpec('tau', float(tau),
                      "confidence threshold: SIFT is asked for frames with CRFH confidence below it and for frames "
                      "CRFH finds novel (novelty > 1: CRFH alone cannot call a frame unknown), never for "
                      "uninformative ones (default: the model's tau for the method; .inf: every informative "
                      "frame, the temporal gate does not apply; -.inf: only the novel ones); changeable at run "
                      "time", read_only=False, finite=False),
        ParameterSpec('sift_timeout', 0.5, 'seconds to wait for the SIFT node before deciding by CRFH alone '
                                           '(flagged sift: timeout); changeable at run time',
                      read_only=False, low=0.01, high=60.0),
        ParameterSpec('temporal_gate', float(gate or 0.0),
                      "an unsure frame whose CRFH place has at least this probability under the temporal filter's "
                      "prior is decided by CRFH, without SIFT (flagged 'temporal gate'); 0: off (default: the "
                      "model's gate for the method, 0 when it has none); changeable at run time",
                      read_only=False, low=0.0, high=1.0))}
