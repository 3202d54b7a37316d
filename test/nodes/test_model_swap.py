"""Running nodes take a new model without a restart: the `model` parameter (and `~/reload`) on both nodes.

ROS-free parts (the path check, the background loader, the streaming cascade's request ids), the place
node in process (frames in flight finish with their model, in frame order; failed swaps), and a live
place + SIFT node pair swapped mid-stream at 15 fps."""
from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONNECTED, NodeProcess, diag_values, image_msg, wait_until
from rclpy.parameter import Parameter

from place_recognition.evaluation.live_rating import compare, live_tau
from place_recognition.nodes.common import WARN
from place_recognition.nodes.model_swap import ModelLoader, model_path_problem
from place_recognition.util.blas import one_blas_thread
from place_recognition.wire.decisions import PlaceDecision, PlaceSet
from place_recognition.wire.sift import SiftReply


@pytest.fixture(scope='session')
def second_model(synth_dataset, live_dir):
    """Another model of the synthetic places (trained on every 2nd frame: another identity, other scores),
    and a folder whose model.json is broken."""
    from place_recognition.model.place_model import PlaceModel
    from place_recognition.training.train import TrainingOptions, train_model
    path = live_dir / 'second_model'
    train_model(synth_dataset, TrainingOptions(cues=('crfh', 'sift'), every=2, folds=3)).save(path, overwrite=True)
    broken = live_dir / 'broken_model'
    shutil.copytree(path, broken, dirs_exist_ok=True)
    (broken / 'model.json').write_text('{"format": ')
    return PlaceModel.load(path), path, broken


# --------------------------------------------------------------------------- ROS-free
def test_a_model_value_that_is_obviously_no_model_folder_is_refused_at_once(tmp_path, live_model):
    assert 'no such folder' in model_path_problem(str(tmp_path / 'nope'))
    (tmp_path / 'file').write_text('x')
    assert 'not a folder' in model_path_problem(str(tmp_path / 'file'))
    assert 'no model.json' in model_path_problem(str(tmp_path))
    assert 'must be a string' in model_path_problem(3)
    assert model_path_problem(str(live_model[1])) is None


def test_the_loader_loads_in_the_background_one_model_at_a_time(live_model, second_model):
    loader, results, gate = ModelLoader('test.loader'), [], threading.Event()

    def build(model):
        gate.wait(10)
        return model.identity
    assert loader.start(str(live_model[1]), build, lambda *a: results.append(a))
    assert loader.busy and not loader.start(str(second_model[1]), build, lambda *a: results.append(a))
    gate.set()
    wait_until(lambda: results, what='the load')
    assert results[0][:2] == (live_model[0].identity, None) and not loader.busy
    assert loader.start(str(second_model[2]), build, lambda *a: results.append(a))
    wait_until(lambda: len(results) == 2, what='the broken load')
    assert results[1][0] is None and 'not valid JSON' in results[1][1]


def test_streaming_cascades_of_two_models_keep_their_request_ids_apart(live_model, live_frames):
    from place_recognition.runtime.cascade import Cascade
    from place_recognition.runtime.streaming import StreamingCascade
    engine = StreamingCascade(Cascade(live_model[0], 'moaa', np.inf), first_id=41)
    (request,) = engine.submit(next(live_frames.iter_images()), 1.0, now=0.0).requests
    assert request.request_id == 41 and engine.holds(41) and not engine.holds(1)


# --------------------------------------------------------------------------- in process
class Node:
    """A PlaceNode (not spun) with its decisions, requests, ~/places and diagnostics captured."""

    def __init__(self, monkeypatch, path, ns, **params):
        from place_recognition.nodes.place_node import PlaceNode
        from place_recognition.wire.sift import SiftRequest
        self.node = PlaceNode(namespace=ns, parameter_overrides=[
            Parameter('model', value=str(path)), Parameter('temporal_gate', value=0.0),
            *[Parameter(k, value=v) for k, v in params.items()]])
        self.decisions, self.requests, self.places, self.diagnostics = [], [], [], []
        node = self.node
        monkeypatch.setattr(node._decision_pub, 'publish', lambda m: self.decisions.append(PlaceDecision.from_msg(m)))
        monkeypatch.setattr(node._places_pub, 'publish', lambda m: self.places.append(PlaceSet.from_msg(m)))
        monkeypatch.setattr(node._diag_pub, 'publish', lambda m: self.diagnostics.append(m.status[0]))
        monkeypatch.setattr(node._request_pub, 'publish', lambda m: self.requests.append(SiftRequest.from_json(m.data)))
        monkeypatch.setattr(node, '_sift_reachable', lambda: True)

    def tick(self):
        self.node._publish_diagnostics()
        return self.diagnostics[-1]

    def reply(self, request, model, output=None, error=None):
        self.node._on_reply(type('Msg', (), {'data': SiftReply(request.request_id, request.client, model.identity,
                                                               output, error, '/sift').to_json()})())


def sift_output(model, image) -> dict:
    cue = model.cue('sift')
    return cue.evaluate(cue.cue.extract(image)).to_dict()


@pytest.fixture
def node(monkeypatch, probe):
    made = []

    def factory(path, ns, **params):
        made.append(Node(monkeypatch, path, ns, **params))
        return made[-1]
    yield factory
    for n in made:
        n.node.close()
        n.node.destroy_node()


def test_frames_in_flight_finish_with_their_model_and_decisions_stay_in_frame_order(node, live_model, second_model,
                                                                                 live_frames):
    """Frame 0 waits for SIFT with model A when the node swaps to B; frame 1 (model B) is answered first but
    published after frame 0, which a reply from model B cannot decide (refused, flagged)."""
    a, b = live_model[0], second_model[0]
    n = node(live_model[1], '/swap_inproc', tau=1e9, sift_timeout=30.0)
    image = next(live_frames.iter_images())
    n.node._on_image(image_msg(image, 1))
    wait_until(lambda: n.requests, what='the request of frame 0')
    assert n.node.set_parameters([Parameter('model', value=str(second_model[1]))])[0].successful
    wait_until(lambda: n.node.model.identity == b.identity, what='the swap')
    assert n.places[-1].model == b.identity
    n.node._on_image(image_msg(image, 2))
    wait_until(lambda: len(n.requests) == 2, what='the request of frame 1')
    first, second = n.requests
    assert (first.model, second.model) == (a.identity, b.identity) and second.request_id > first.request_id
    n.reply(second, b, output=sift_output(b, image))
    time.sleep(0.2)
    assert n.decisions == []                          # frame 1 waits behind frame 0
    n.reply(first, b, output=sift_output(b, image))   # scores of the other model: refused
    wait_until(lambda: len(n.decisions) == 2, what='both decisions')
    d0, d1 = n.decisions
    assert (d0.frame, d0.model, d1.frame, d1.model) == (0, a.identity, 1, b.identity)
    assert d0.cues == ['crfh'] and d0.flags[0].startswith('sift: model mismatch: the reply names model')
    assert d1.cues == ['crfh', 'sift'] and not d1.flags
    values = diag_values(n.tick())
    assert values['model'] == b.identity and values['model path'] == str(second_model[1])
    assert values['model swaps'] == '1' and values['first frame of the model'] == '1'
    assert values['decisions'] == '2' and values['SIFT replies'] == '2'     # counts over both models


def test_a_swap_to_a_model_without_sift_says_no_sift_node_is_needed(node, live_model, synth_dataset, live_dir):
    """~/places and the diagnostics follow the running model: after a swap to a CRFH-only model no SIFT node is
    needed (they said connected), and the new model's first frame is not yet known (it said `startup`)."""
    from place_recognition.training.train import TrainingOptions, train_model
    crfh_only = live_dir / 'crfh_only_model'
    train_model(synth_dataset, TrainingOptions(cues=('crfh',), every=2, folds=3)).save(crfh_only, overwrite=True)
    n = node(live_model[1], '/swap_crfh', tau=-1e9)
    n.node._publish_places()
    assert n.places[-1].sift_connected is not None and diag_values(n.tick())['SIFT node connected'] != 'not needed'
    assert n.node.set_parameters([Parameter('model', value=str(crfh_only))])[0].successful
    wait_until(lambda: n.places and n.places[-1].cues == ['crfh'], what='the swap')
    assert n.places[-1].sift_connected is None
    values = diag_values(n.tick())
    assert values['SIFT node connected'] == 'not needed' and values['first frame of the model'] == 'none yet'


def test_a_failed_swap_leaves_the_old_model_running_and_says_why(node, live_model, second_model, live_frames,
                                                                 tmp_path):
    n = node(live_model[1], '/swap_fail', tau=-1e9)
    a = live_model[0]
    result = n.node.set_parameters([Parameter('model', value=str(tmp_path / 'nope'))])[0]
    assert not result.successful and 'no such folder' in result.reason
    assert n.node.set_parameters([Parameter('model', value=str(second_model[2]))])[0].successful   # loads, fails
    wait_until(lambda: n.node.swap.failed == 2, what='the broken load')
    wait_until(lambda: n.node.get_parameter('model').value == str(live_model[1]), what='the parameter set back')
    status = n.tick()
    values = diag_values(status)
    assert values['model'] == a.identity and values['model swaps failed'] == '2' and values['model swaps'] == '0'
    assert 'not valid JSON' in values['model swap error'] and 'model swap failed' in status.message
    assert status.level[0] == WARN
    n.node._on_image(image_msg(next(live_frames.iter_images()), 1))
    wait_until(lambda: n.decisions, what='a decision')
    assert n.decisions[0].model == a.identity


def test_reload_loads_the_folder_again(node, live_model, tmp_path, live_frames):
    from std_srvs.srv import Trigger
    folder = tmp_path / 'model'
    shutil.copytree(live_model[1], folder)
    n = node(folder, '/swap_reload', tau=-1e9)
    manifest = json.loads((folder / 'model.json').read_text())
    manifest['training']['note'] = 'retrained in place'
    (folder / 'model.json').write_text(json.dumps(manifest))
    response = n.node._on_reload(Trigger.Request(), Trigger.Response())
    assert response.success and str(folder) in response.message
    wait_until(lambda: n.node.model.identity != live_model[0].identity, what='the reloaded model')
    n.node._on_image(image_msg(next(live_frames.iter_images()), 1))
    wait_until(lambda: n.decisions, what='a decision')
    assert n.decisions[0].model == n.node.model.identity == n.places[-1].model


# --------------------------------------------------------------------------- a swap decides as a restart
YAML = Path(__file__).resolve().parents[2] / 'config' / 'place_recognition.yaml'


@pytest.fixture(scope='session')
def gated_model(second_model, live_dir):
    """The second model with a temporal gate of its own for moaa: its tau and gate both differ from the live
    model's (0.6 against off)."""
    from place_recognition.model.place_model import PlaceModel
    path = live_dir / 'gated_model'
    shutil.copytree(second_model[1], path, dirs_exist_ok=True)
    manifest = json.loads((path / 'model.json').read_text())
    manifest['calibration']['temporal']['gate']['moaa'] = 0.6
    (path / 'model.json').write_text(json.dumps(manifest))
    return PlaceModel.load(path), path


def bundled_yaml(model_path, **startup) -> list[Parameter]:
    """The bundled config/place_recognition.yaml's place_node parameters with `model` and `startup` set."""
    from rclpy.parameter import parameter_dict_from_yaml_file
    values = parameter_dict_from_yaml_file(str(YAML), target_nodes=['/**/place_node'])
    params = {p.name: Parameter.from_parameter_msg(p) for p in values.values()}
    params.update({k: Parameter(k, value=v) for k, v in {'model': str(model_path), **startup}.items()})
    return list(params.values())


def started(monkeypatch, ns: str, params: list[Parameter]):
    """A PlaceNode (not spun) with no SIFT node and its decisions and ~/places captured."""
    from place_recognition.nodes.place_node import PlaceNode
    n = PlaceNode(namespace=ns, parameter_overrides=params)
    n.decisions, n.places = [], []
    monkeypatch.setattr(n._decision_pub, 'publish', lambda m: n.decisions.append(PlaceDecision.from_msg(m)))
    monkeypatch.setattr(n._places_pub, 'publish', lambda m: n.places.append(PlaceSet.from_msg(m)))
    monkeypatch.setattr(n, '_sift_reachable', lambda: False)
    return n


def decided(n, images) -> list[tuple]:
    """Every field of the decisions of `images`, one frame at a time, stamped 0.2 s apart."""
    for k, image in enumerate(images):
        n._on_image(_stamped(image, 50.0 + 0.2 * k))
        wait_until(lambda k=k: len(n.decisions) == k + 1, what=f'decision {k}')
    return [(d.label, d.confidence, d.confident, d.cues, d.flags, d.tau, d.filtered, d.reliable, d.unknown)
            for d in n.decisions]


def _stamped(image, sec: float):
    msg = image_msg(image, 0)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(round(sec * 1e9), 1_000_000_000)
    return msg


@pytest.mark.parametrize('startup, at_run_time', [({}, {}), ({'tau': 0.05}, {}), ({}, {'temporal_gate': 0.3})],
                         ids=['nothing set', 'tau set at startup', 'gate set at run time'])
def test_a_swap_decides_as_a_restart_with_the_new_model_and_the_parameters_the_user_set(
        probe, monkeypatch, live_model, gated_model, live_frames, startup, at_run_time):
    """With the bundled YAML, `model` set to another model: tau and the temporal gate the user never set are the
    new model's (the node kept the old model's), the ones set on the command line, in a params file or at run
    time stay; the node then decides every frame as a fresh start with that model and those settings does."""
    (a, a_path, _), (b, b_path) = live_model, gated_model
    assert not {'tau', 'temporal_gate'} & {p.name for p in bundled_yaml(a_path)}    # left to the model
    assert a.tau['moaa'] != b.tau['moaa']
    nodes = [started(monkeypatch, '/swap_like_restart', bundled_yaml(a_path, **startup))]
    try:
        swapped = nodes[0]
        for name, value in at_run_time.items():
            assert swapped.set_parameters([Parameter(name, value=value)])[0].successful
        assert swapped.set_parameters([Parameter('model', value=str(b_path))])[0].successful
        wait_until(lambda: swapped.model.identity == b.identity, what='the swap')
        nodes.append(started(monkeypatch, '/fresh_start', bundled_yaml(b_path, **startup, **at_run_time)))
        fresh = nodes[1]
        names = ('tau', 'temporal_gate', 'sift_timeout', 'method')
        assert [swapped.get_parameter(k).value for k in names] == [fresh.get_parameter(k).value for k in names]
        settings = lambda n: (n.stream.method, n.stream.tau, n.stream.gate_threshold, n.stream.timeout)  # noqa: E731
        assert settings(swapped) == settings(fresh)
        tau, gate = startup.get('tau', b.tau['moaa']), at_run_time.get('temporal_gate', 0.6)
        assert swapped.stream.tau == pytest.approx(tau) and swapped.stream.gate_threshold == pytest.approx(gate)
        assert swapped.places[-1].model == b.identity                  # published by the swap
        fresh._publish_places()
        assert swapped.places[-1] == fresh.places[-1]
        images = list(live_frames.iter_images())
        assert decided(swapped, images) == decided(fresh, images)
    finally:
        for n in nodes:
            n.close()
            n.destroy_node()


# --------------------------------------------------------------------------- live pair
def test_a_live_pair_swaps_models_mid_stream_without_losing_a_frame(probe, live_model, second_model, live_frames,
                                                                    tau_split):
    """15 fps into a place + SIFT node pair; `model` set on the SIFT node, then on the place node, mid-stream.
    Every frame sent gets one decision naming its model; model B's decisions are what B's offline cascade
    decides for those frames; a failed swap afterwards leaves B running with the reason in diagnostics."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from place_recognition.reliability.temporal import TemporalFilter
    from place_recognition.runtime.cascade import Cascade
    from place_recognition.runtime.streaming import StreamingCascade
    a, b = live_model[0], second_model[0]
    common = {'method': 'moaa'}
    place = NodeProcess('place_node', {**common, 'model': str(live_model[1]), 'tau': f'{tau_split:.12f}',
                                       'temporal_gate': 0.0, 'sift_timeout': 5.0, 'queue_size': 100,
                                       'max_pending_sift': 100,
                                       # a loaded machine may stall the executor for a moment: the reader
                                       # keeps the frames meanwhile (a swap that lost one would show below)
                                       'qos_overrides./swap/image.subscription.depth': 60}, '/swap')
    sift = NodeProcess('sift_node', {'model': str(live_model[1]), 'queue_size': 100}, '/swap')
    images = list(live_frames.iter_images())
    seen = probe.record(String, '/swap/place_node/decision', QoSProfile(depth=1000,
                                                                        reliability=ReliabilityPolicy.RELIABLE))
    places = probe.record(String, '/swap/place_node/places', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    sent, stop = [], threading.Event()
    try:
        place.wait_ready()
        sift.wait_ready()
        place.wait_for(CONNECTED)
        probe.wait_matched('/swap/place_node/decision')         # a decision published before is lost to us
        pub = probe.publisher(type(image_msg(images[0], 1)), '/swap/image')

        def camera() -> None:
            period, start = 1 / 15, time.monotonic()
            while not stop.is_set():
                k = len(sent)
                msg = image_msg(images[k % len(images)], 0)
                total = 100_000_000_000 + round(k * 1e9 / 15)
                msg.header.stamp.sec, msg.header.stamp.nanosec = total // 1_000_000_000, total % 1_000_000_000
                pub.publish(msg)
                sent.append((time.monotonic(), total))
                time.sleep(max(0.0, start + (k + 1) * period - time.monotonic()))
        thread = threading.Thread(target=camera, daemon=True)
        thread.start()
        time.sleep(2.0)
        assert probe.set_parameter('/swap/sift_node', 'model', str(second_model[1])).successful
        sift.wait_for('in place of')           # the swap's line (the start says 'loaded in' too)
        swapped = time.monotonic()
        time.sleep(1.0)                       # model A's frames meanwhile: the SIFT node answers them with A
        assert probe.set_parameter('/swap/place_node', 'model', str(second_model[1])).successful
        place.wait_for('in place of')
        switched = time.monotonic()
        time.sleep(3.0)
        stop.set()
        thread.join(5)
        try:
            wait_until(lambda: len(seen) >= len(sent), 30.0, 'a decision for every frame')
        except AssertionError as e:
            got = sorted(PlaceDecision.from_msg(m).frame for _, m in seen)
            missing = sorted(set(range(len(sent))) - set(got))
            raise AssertionError(f'{e}: {len(sent)} sent, {len(seen)} decided, missing frames {missing[:20]}; '
                                 f'place node:\n' + '\n'.join(place.lines[-25:])) from None
        time.sleep(0.5)
        docs = [PlaceDecision.from_msg(m) for _, m in seen]
        assert sorted(d.frame for d in docs) == list(range(len(sent)))           # none dropped, none twice
        assert [d.frame for d in docs] == list(range(len(sent)))                 # in frame order
        models = [d.model for d in docs]
        k = models.index(b.identity)
        assert set(models[:k]) == {a.identity} and set(models[k:]) == {b.identity}, models
        assert len(sent) - k >= 20, (k, len(sent))
        assert not any(f.startswith('sift: model mismatch') for d in docs for f in d.flags)
        received = {total: t for t, total in sent}
        assert any('sift' in d.cues for d in docs[k:])
        assert any('sift' in d.cues and received[d.stamp.nanoseconds] > swapped for d in docs[:k])
        # model B's decisions are B's offline cascade from the swap on (its filter starts with the swap)
        cascade = Cascade(b, 'moaa', tau_split)
        filt = TemporalFilter.from_model(b, 'moaa') if b.calibration.temporal else None
        offline = StreamingCascade(cascade, filt, None)
        with one_blas_thread():               # as the nodes compute (SIFT's float32 products round by thread count)
            mismatches = [(d.frame, why) for d in docs[k:]
                          if (why := compare(d, offline.run(images[d.frame % len(images)], d.stamp.seconds,
                                                            tau=live_tau(d))))]
        assert not mismatches, mismatches
        assert PlaceSet.from_msg(places[-1][1]).model == b.identity
        values = diag_values(probe.diagnostic('swap/place_node: place recognition', newer_than=time.monotonic()))
        assert values['model'] == b.identity and values['model swaps'] == '1'
        assert values['model path'] == str(second_model[1]) and values['frames dropped'] == '0'
        sift_values = diag_values(probe.diagnostic('swap/sift_node: SIFT cue', newer_than=time.monotonic()))
        assert sift_values['model'] == b.identity and a.identity in sift_values['models held']

        # the figures for docs/ros2.md ("Swapping the model")
        load_s = float(values['model load s'])
        around = [d.latency_ms for d in docs if abs(received[d.stamp.nanoseconds] - switched) < 1.0]
        before = [d.latency_ms for d in docs if received[d.stamp.nanoseconds] < swapped - 0.5]
        print(f'\nswap: {len(sent)} frames, first of model B: {k}; place node load {load_s:.2f} s, SIFT node '
              f'load {float(sift_values["model load s"]):.2f} s; decision '
              f'latency p50/p95 ms before {np.percentile(before, 50):.1f}/{np.percentile(before, 95):.1f}, '
              f'within 1 s of the switch {np.percentile(around, 50):.1f}/{np.percentile(around, 95):.1f}, '
              f'max {max(around):.1f}')

        # a failed swap: B keeps deciding, diagnostics say why
        result = probe.set_parameter('/swap/place_node', 'model', '/no/such/model')
        assert not result.successful and 'no such folder' in result.reason
        assert probe.set_parameter('/swap/place_node', 'model', str(second_model[2])).successful
        place.wait_for('model swap failed after')
        values = diag_values(probe.diagnostic('swap/place_node: place recognition', newer_than=time.monotonic()))
        assert values['model'] == b.identity and values['model swaps failed'] == '2'
        assert 'not valid JSON' in values['model swap error']
        count = len(seen)
        pub.publish(image_msg(images[0], 200))
        wait_until(lambda: len(seen) > count, what='a decision after the failed swap')
        assert PlaceDecision.from_msg(seen[-1][1]).model == b.identity
        assert not probe.set_parameter('/swap/sift_node', 'model', '/no/such/model').successful
    finally:
        stop.set()
        sift.stop()
        place.stop()


class _ParamNode:
    """What set_back touches of a node: the `model` parameter, and set_parameters as a destroyed node has it."""

    def __init__(self, value: str, destroyed: bool):
        self.value, self.destroyed, self.sets = value, destroyed, []

    def get_parameter(self, name):
        from types import SimpleNamespace
        return SimpleNamespace(value=self.value)

    def set_parameters(self, params):
        if self.destroyed:      # rclpy after destroy_node: its parameter event publisher is None
            raise AttributeError("'NoneType' object has no attribute 'publish'")
        self.sets.append(params[0].value)


@pytest.mark.parametrize('closing', [False, True])
def test_a_failed_swap_sets_the_model_parameter_back_unless_the_node_is_closing(closing):
    from place_recognition.nodes.model_swap import set_back
    node = _ParamNode('/new/model', destroyed=False)
    set_back(node, '/new/model', '/old/model', wait=0.1, alive=lambda: not closing)
    assert node.sets == ([] if closing else ['/old/model'])
    # a node destroyed between the check and the call (shut down during a failed swap): the shutdown, not a fault
    gone = _ParamNode('/new/model', destroyed=True)
    states = iter([True, True, False])              # alive for the wait and the check, closed by the call
    set_back(gone, '/new/model', '/old/model', wait=0.1, alive=lambda: next(states, False))
    with pytest.raises(AttributeError):             # while the node lives, a failure is a fault and raises
        set_back(_ParamNode('/new/model', destroyed=True), '/new/model', '/old/model', wait=0.1)
