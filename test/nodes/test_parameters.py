"""Parameters: declared with descriptors and ranges, the shipped YAML names only declared ones, bad starts are one
line."""
from __future__ import annotations

from pathlib import Path

import pytest
from conftest import NodeProcess
from rclpy.parameter import Parameter, parameter_dict_from_yaml_file

from place_recognition.nodes.place_node import PlaceNode
from place_recognition.nodes.sift_node import SiftNode

YAML = Path(__file__).resolve().parents[2] / 'config' / 'place_recognition.yaml'


def overrides(node_name: str, model_path: Path) -> list[Parameter]:
    values = parameter_dict_from_yaml_file(str(YAML), target_nodes=[f'/**/{node_name}'])
    params = [Parameter.from_parameter_msg(p) for p in values.values()]
    return [p for p in params if p.name != 'model'] + [Parameter('model', value=str(model_path))]


@pytest.mark.parametrize('cls, name', [(PlaceNode, 'place_node'), (SiftNode, 'sift_node')])
def test_yaml_names_declared_parameters_with_descriptions(probe, live_model, cls, name):
    _, path, _ = live_model
    params = overrides(name, path)
    node = cls(parameter_overrides=params)
    try:
        for p in params:
            assert node.has_parameter(p.name), f'{YAML} sets {p.name}, which {name} does not declare'
            assert node.get_parameter(p.name).value == p.value
        for descriptor in node.describe_parameters([n for n in node._parameters if n != 'use_sim_time']):
            assert descriptor.description, descriptor.name
        assert not node.describe_parameter('model').read_only          # settable at run time (model swap)
        if cls is PlaceNode:
            assert not node.describe_parameter('tau').read_only \
                and not node.describe_parameter('sift_timeout').read_only
            assert node.describe_parameter('queue_size').integer_range[0].from_value == 1
            assert node.get_parameter('tau').value == pytest.approx(live_model[0].tau['moaa'])   # the model's
            assert not node.describe_parameter('temporal_gate').read_only
            assert node.get_parameter('temporal_gate').value == (live_model[0].calibration.gate['moaa'] or 0.0)
    finally:
        node.close()
        node.destroy_node()


def test_out_of_range_values_are_refused_by_the_declared_ranges(probe, live_model):
    node = PlaceNode(parameter_overrides=[Parameter('model', value=str(live_model[1]))])
    try:
        result = node.set_parameters([Parameter('sift_timeout', value=120.0)])[0]
        assert not result.successful
        result = node.set_parameters([Parameter('tau', value=float('nan'))])[0]
        assert not result.successful and 'tau must be a number' in result.reason
        assert node.set_parameters([Parameter('tau', value=float('inf'))])[0].successful
        assert node.cascade.tau == float('inf')
        result = node.set_parameters([Parameter('model', value='/elsewhere')])[0]                 # no such folder
        assert not result.successful and "model = '/elsewhere': no such folder" in result.reason
        for bad in (1.5, -0.1, float('nan')):
            assert not node.set_parameters([Parameter('temporal_gate', value=bad)])[0].successful
        assert node.set_parameters([Parameter('temporal_gate', value=0.0)])[0].successful
        assert node._gate.threshold is None                                                       # 0: off
        assert node.set_parameters([Parameter('temporal_gate', value=0.9)])[0].successful
        assert node._gate.threshold == 0.9
    finally:
        node.close()
        node.destroy_node()


@pytest.mark.parametrize('params, message', [
    ({'model': '/no/such/model'}, "parameter 'model' = '/no/such/model': /no/such/model: no such model folder"),
    ({'method': 'best'}, "parameter 'method' = 'best': expected one of oao, oaa, moaa, moaa-oof or empty"),
])
def test_a_node_that_cannot_start_says_why_in_one_line_and_exits_1(live_model, params, message):
    params = {'model': str(live_model[1]), **params}
    node = NodeProcess('place_node', params)
    node.proc.wait(60)
    node.stop()
    assert node.proc.returncode == 1
    assert message in node.output and 'Traceback' not in node.output


def test_sift_node_needs_a_model_with_a_sift_cue(tmp_path, synth_dataset):
    from place_recognition.training.train import TrainingOptions, train_model
    crfh_only = train_model(synth_dataset, TrainingOptions(cues=('crfh',), every=2, folds=2))
    crfh_only.save(tmp_path / 'crfh')
    node = NodeProcess('sift_node', {'model': str(tmp_path / 'crfh')})
    node.proc.wait(60)
    node.stop()
    assert node.proc.returncode == 1 and 'has no sift cue' in node.output


STARTUP_FAILURES = [       # (node, parameters, the one line's text)
    ('place_node', {'tau': 'abc'}, "parameter 'tau' must be a number, got 'abc'"),
    ('place_node', {'sift_timeout': -1}, "parameter 'sift_timeout' must be a number from 0.01 to 60, got -1"),
    ('place_node', {'temporal_gate': 2}, "parameter 'temporal_gate' must be a number from 0 to 1, got 2"),
    ('place_node', {'queue_size': 0}, "parameter 'queue_size' must be an integer from 1 to 100, got 0"),
    ('place_node', {'queue_size': 'abc'}, "parameter 'queue_size' must be an integer from 1 to 100, got 'abc'"),
    ('place_node', {'max_pending_sift': 0}, "parameter 'max_pending_sift' must be an integer from 1 to 1000, got 0"),
    ('place_node', {'max_image_pixels': 0}, "parameter 'max_image_pixels' must be an integer from 1 to"),
    ('place_node', {'compressed': 'maybe'}, "parameter 'compressed' must be true or false, got 'maybe'"),
    ('place_node', {'qos_overrides.{ns}/image.subscription.reliability': 'sometimes'},
     'qos_overrides.{ns}/image.subscription.{{reliability,history,depth}}: Unexpected QoS override'),
    ('place_node', {'qos_overrides.{ns}/image.subscription.depth': 0}, 'depth must be at least 1 with keep_last'),
    ('sift_node', {'queue_size': 0}, "parameter 'queue_size' must be an integer from 1 to 1000, got 0"),
    ('sift_node', {'max_image_pixels': 'big'}, "parameter 'max_image_pixels' must be an integer"),
]


def test_bad_startup_parameters_are_one_fatal_line_and_exit_1_and_yaml_integers_start(live_model, tmp_path):
    """Out of range or of the wrong type: one FATAL line naming the parameter, exit 1, no traceback. A
    params file writing integers for double parameters (`sift_timeout: 1`, `temporal_gate: 0`) starts."""
    yaml = tmp_path / 'ints.yaml'
    yaml.write_text('/**:\n  ros__parameters:\n    sift_timeout: 1\n    temporal_gate: 0\n    tau: 1\n')
    model = {'model': str(live_model[1])}
    started = NodeProcess('place_node', model, '/yaml_ints', params_file=str(yaml))
    failing = [(NodeProcess(node, {**model, **{k.format(ns=f'/bad_start_{i}'): v for k, v in params.items()}},
                            f'/bad_start_{i}'), text.format(ns=f'/bad_start_{i}'))
               for i, (node, params, text) in enumerate(STARTUP_FAILURES)]
    try:
        started.wait_ready()
        assert 'tau 1, temporal gate off' in started.output
        for process, text in failing:
            process.proc.wait(90)
            process.stop()
            lines = [line for line in process.lines if line.strip()]
            if any('[FATAL]' in line and 'qos_overrides' in line for line in lines):
                # QoS overrides are checked as the subscription is made, after the model's lines
                lines = [line for line in lines if not line.startswith('[INFO]')]
            assert process.proc.returncode == 1, process.output
            assert len(lines) == 1 and '[FATAL]' in lines[0] and text in lines[0], process.output
            assert f'[{process.namespace.strip("/")}.{process.node}]' in lines[0], lines[0]   # the node's name
    finally:
        started.stop()
        for process, _ in failing:
            process.stop()
    assert started.proc.returncode == 0


def test_the_bundled_yaml_reaches_nodes_in_a_namespace(live_model, tmp_path):
    """The shipped YAML's node keys match /r1/place_node and /r1/sift_node too: a copy of it with the
    test model and another method (and nothing else changed) is what the namespaced nodes start with."""
    import yaml
    model = live_model[0]
    doc = yaml.safe_load(YAML.read_text())
    for key, values in doc.items():
        values['ros__parameters']['model'] = str(live_model[1])
        if key.rsplit('/', 1)[-1] == 'place_node':
            values['ros__parameters']['method'] = 'oaa'
    copy = tmp_path / 'place_recognition.yaml'
    copy.write_text(yaml.safe_dump(doc))
    nodes = [NodeProcess(name, namespace='/yaml_ns/r1', params_file=str(copy)) for name in ('place_node', 'sift_node')]
    try:
        for n in nodes:
            n.wait_ready()
        place, sift = nodes
        assert f'model {model.identity} (' in place.output and ', method oaa, ' in place.output, place.output
        assert f'model {model.identity}: answering SIFT requests on /yaml_ns/r1/sift_request' in sift.output
    finally:
        for n in nodes:
            assert n.stop() == 0, n.output


def test_integers_are_accepted_for_double_parameters_through_the_parameter_service(probe, graph):
    """`ros2 param set /place_node sift_timeout 3` sends an integer; it was refused as the wrong type."""
    assert probe.set_parameter('/place_node', 'sift_timeout', 3).successful
    assert probe.set_parameter('/place_node', 'temporal_gate', 0).successful
    refused = probe.set_parameter('/place_node', 'sift_timeout', 0)
    assert not refused.successful
