"""`place_node`'s camera subscription: its QoS (overridable by `qos_overrides.*`), the events that tell why
frames do not arrive, and the reason given when none come."""
from __future__ import annotations

import warnings
from collections.abc import Callable

from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import InvalidQosOverridesError, QoSOverridingOptions
from sensor_msgs.msg import CompressedImage, Image

from place_recognition.nodes.common import StartupError
from place_recognition.util.errors import one_line

IMAGE_DEPTH = 5


def image_qos() -> QoSProfile:
    """The image subscription's QoS before its overrides (a new profile each time: rclpy writes the
    `qos_overrides.*` parameters into the one it is given)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=IMAGE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def qos_text(qos: QoSProfile) -> str:
    """e.g. 'reliable, keep_last 5'."""
    depth = f' {qos.depth}' if qos.history == HistoryPolicy.KEEP_LAST else ''
    return f'{qos.reliability.name.lower()}, {qos.history.name.lower()}{depth}'


def _check_image_qos(qos: QoSProfile) -> SetParametersResult:
    if qos.history == HistoryPolicy.KEEP_LAST and qos.depth < 1:
        return SetParametersResult(successful=False, reason=f'depth must be at least 1 with keep_last, got {qos.depth}')
    return SetParametersResult(successful=True)


def image_topic(compressed: bool) -> str:
    """The camera topic place_node subscribes to: `image`, or `image/compressed` with `compressed:=true`."""
    return 'image/compressed' if compressed else 'image'


def subscribe_images(node, compressed: bool, on_image: Callable, on_incompatible_qos: Callable,
                     on_frames_lost: Callable, on_publishers_matched: Callable):
    """(subscription, its QoS): the camera subscription, its QoS settable by `qos_overrides.<topic>.
    subscription.*` (read-only parameters rclpy declares); StartupError for a bad override.

    `on_image(msg, info)` gets each frame with rclpy's message info (its `publication_sequence_number`
    tells frames lost on the way from pauses, `runtime.stamps.StampGaps`); `on_publishers_matched(info)`
    each time a publisher of the topic is matched or leaves."""
    topic = image_topic(compressed)
    qos = image_qos()
    events = SubscriptionEventCallbacks(incompatible_qos=on_incompatible_qos, message_lost=on_frames_lost,
                                        matched=on_publishers_matched)
    try:
        with warnings.catch_warnings():          # rclpy warns of depth 0 itself; _check_image_qos says it
            warnings.simplefilter('ignore', UserWarning)
            sub = node.create_subscription(
                CompressedImage if compressed else Image, topic, lambda msg, info: on_image(msg, info), qos,
                qos_overriding_options=QoSOverridingOptions.with_default_policies(callback=_check_image_qos),
                event_callbacks=events)
    except (ParameterException, InvalidQosOverridesError, RuntimeError, ValueError) as e:
        raise StartupError(f'parameters qos_overrides.{node.resolve_topic_name(topic)}.subscription.'
                           f'{{reliability,history,depth}}: {one_line(e, whole=True)}') from None
    return sub, qos


def qos_parameter(sub, policy: str = 'reliability') -> str:
    """The parameter that overrides one QoS policy of `sub`."""
    return f'qos_overrides.{sub.topic_name}.subscription.{policy}'


def no_frames_reason(node, sub, qos: QoSProfile, window: int) -> str:
    """Why no frame arrived within `window` seconds: no publisher, only publishers this subscription cannot
    match, or matched publishers whose frames do not come."""
    topic = sub.topic_name
    matched = sub.get_publisher_count()
    if matched:
        text = f'no frames for {window} s from {matched} matched publisher(s) on {topic}'
        if qos.reliability != ReliabilityPolicy.RELIABLE:
            text += f' ({qos_text(qos)}: large frames can be lost in transport)'
        return text
    others = node.get_publishers_info_by_topic(topic)
    if not others:
        return f'no frames: no publisher on {topic}'
    best_effort = sum(o.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for o in others)
    if best_effort and qos.reliability == ReliabilityPolicy.RELIABLE:
        return (f'no frames: {best_effort} publisher(s) on {topic} offer best effort, this subscription is '
                f'reliable (set {qos_parameter(sub)}:=best_effort)')
    return f'no frames: {len(others)} publisher(s) on {topic} with a QoS this subscription cannot match'
