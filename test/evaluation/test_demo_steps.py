"""The demo's steps around its loop (`evaluation.demo`): through the nodes a caller starts, the fallback to
this process, the output folder and the model check; and the CLI's fallback when ROS is not importable."""
import io
import sys
from contextlib import redirect_stdout

import pytest

from place_recognition.data.dataset import Dataset
from place_recognition.evaluation.demo import (
    DEMO_MARKER,
    DemoError,
    NodesUnavailable,
    check_demo_model,
    classify_run,
    prepare_demo_out,
)


@pytest.fixture(scope='module')
def frames_dataset(synth_model, synth_test_frames):
    frames = [img for _, img in synth_test_frames]
    labels = [synth_model.places[p] for p, _ in synth_test_frames]
    return Dataset(names=[f'f{i}' for i in range(len(frames))], labels=labels, root='mem', _frames=frames)


class FakeNodes:
    """What `start_nodes` returns, answering with the in-process cascade; records close and stop."""

    def __init__(self, model):
        from place_recognition.evaluation.demo import cascade_classifier
        self.inner, self.closed, self.stopped = cascade_classifier(model), False, False

    def __call__(self, image):
        return self.inner(image)

    def close(self):
        self.closed = True

    def stop(self):
        self.stopped = True
        return {'place_node': 0, 'sift_node': 0}


def test_the_run_goes_through_the_nodes_and_they_are_stopped(synth_model, frames_dataset):
    nodes, said = FakeNodes(synth_model), []
    with redirect_stdout(io.StringIO()):
        summary = classify_run(frames_dataset, synth_model, lambda: (nodes, nodes.stop), every=4,
                               nodes_log='LOGS', say=said.append)
    assert summary.n_frames == len(frames_dataset) and nodes.closed and nodes.stopped
    assert said[0].startswith('starting place_node') and said[1].startswith('replaying the run into the nodes')
    assert said[-1] == 'nodes stopped (place_node exit 0, sift_node exit 0); their logs: LOGS'


def test_nodes_that_cannot_start_fall_back_to_this_process(synth_model, frames_dataset):
    def start():
        raise NodesUnavailable('no rclpy')
    said = []
    with redirect_stdout(io.StringIO()):
        summary = classify_run(frames_dataset, synth_model, start, every=4, say=said.append)
    assert summary.n_frames == len(frames_dataset)
    assert said[1] == 'the ROS nodes are not available (no rclpy): running the cascade in this process instead'
    assert said[2].startswith('classifying frame by frame with the cascade in this process')


def test_nodes_are_stopped_when_the_loop_fails(synth_model, frames_dataset):
    nodes = FakeNodes(synth_model)
    nodes.inner = lambda image: (_ for _ in ()).throw(RuntimeError('lost the node'))
    with pytest.raises(RuntimeError, match='lost the node'), redirect_stdout(io.StringIO()):
        classify_run(frames_dataset, synth_model, lambda: (nodes, nodes.stop), say=lambda s: None)
    assert nodes.closed and nodes.stopped


def test_the_output_folder_is_only_replaced_when_the_demo_made_it(tmp_path):
    out = tmp_path / 'demo'
    prepare_demo_out(out, overwrite=False)
    assert (out / DEMO_MARKER).is_file()
    (out / 'summary.json').write_text('{}')
    with pytest.raises(DemoError, match='already exists'):
        prepare_demo_out(out, overwrite=False)
    prepare_demo_out(out, overwrite=True)
    assert not (out / 'summary.json').exists()
    mine = tmp_path / 'mine'
    mine.mkdir()
    (mine / 'notes.txt').write_text('keep')
    with pytest.raises(DemoError, match='not a demo output folder'):
        prepare_demo_out(mine, overwrite=True)
    assert (mine / 'notes.txt').read_text() == 'keep'


def test_a_model_of_other_places_is_refused(synth_model):
    with pytest.raises(DemoError, match="knows none of the simulated office's places"):
        check_demo_model(synth_model, 'M', ['kitchen'])
    check_demo_model(synth_model, 'M', [synth_model.places[0], 'kitchen'])


def test_the_cli_demo_falls_back_when_ros_is_not_importable(synth_model, tmp_path, capsys, monkeypatch):
    """Without ROS 2 Python the demo says so and classifies in this process (it used to fail on the
    name of the node error it could not import)."""
    from place_recognition.cli import main
    model_dir = tmp_path / 'model'
    office = synth_model.places   # the demo checks the model knows a simulated place: give it one
    monkeypatch.setattr('place_recognition.simulation.building.PLACES', (office[0],))
    synth_model.save(model_dir)
    monkeypatch.setitem(sys.modules, 'place_recognition.nodes.graph', None)     # `import` raises ImportError
    argv = ['demo', '--model', str(model_dir), '--frames', '20', '--seed', '3', '--every', '10', '--no-report',
            '--out', str(tmp_path / 'out'), '--quiet']
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert 'the ROS nodes are not available (' in printed and 'running the cascade in this process' in printed
    assert 'summary over 20 frames' in printed
