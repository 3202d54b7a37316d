"""Parameters: declared with descriptors and ranges, the shipped YAML names only declared ones, bad starts are one line."""
from __future__ import annotations

from pathlib import Path

import pytest
from conftest import NodeProcess

from rclpy.parameter import Parameter, parameter_dict_from_yaml_file

from place_recognition.nodes.place_node import PlaceNode
from place_recognition.nodes.sift_node import SiftNode

YAML = Path(__file__).resolve().parents[2] / 'config' / 'place_recognition.yaml'


def overrides(node_name: str, model_path: Path) -> list[Parameter]:
    values = parameter_dict_from_yaml_file(str(YAML), target_nodes=[node_name])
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
        assert node.describe_parameter('model').read_only
        if cls is PlaceNode:
            assert not node.describe_parameter('tau').read_only and not node.describe_parameter('sift_timeout').read_only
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
        assert not node.set_parameters([Parameter('model', value='/elsewhere')])[0].successful    # read-only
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
    from place_recognition.training import TrainingOptions, train_model
    crfh_only = train_model(synth_dataset, TrainingOptions(cues=('crfh',), every=2, folds=2))
    crfh_only.save(tmp_path / 'crfh')
    node = NodeProcess('sift_node', {'model': str(tmp_path / 'crfh')})
    node.proc.wait(60)
    node.stop()
    assert node.proc.returncode == 1 and 'has no sift cue' in node.output
