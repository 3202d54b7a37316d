"""colcon build in a fresh workspace, then the installed executables run the way `ros2 run` starts them.

Also: the launch file evaluates (with stand-ins for the `launch` packages, which pip cannot install
here) to both installed executables and the installed parameter YAML.
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest
from conftest import NodeProcess

ROOT = Path(__file__).resolve().parents[2]
COLCON = Path(sys.executable).parent / 'colcon'
SOURCES = ('package.xml', 'setup.py', 'setup.cfg', 'resource', 'place_recognition', 'launch', 'config', 'models')


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if not COLCON.exists():
        pytest.skip(f'colcon is not installed beside {sys.executable} (pip install colcon-common-extensions)')
    ws = tmp_path_factory.mktemp('colcon_ws')
    src = ws / 'src' / 'place_recognition'
    src.mkdir(parents=True)
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns('__pycache__', '*.pyc'))
        elif path.exists():
            shutil.copy2(path, src / name)
    done = subprocess.run([str(COLCON), 'build', '--event-handlers', 'console_direct-'], cwd=ws,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    return ws


def test_installed_layout(workspace):
    prefix = workspace / 'install' / 'place_recognition'
    lib = prefix / 'lib' / 'place_recognition'
    for exe in ('place_node', 'sift_node', 'place-recognition'):
        assert os.access(lib / exe, os.X_OK), exe
    share = prefix / 'share' / 'place_recognition'
    for f in ('package.xml', 'launch/place_recognition.launch.py', 'config/place_recognition.yaml',
              'config/fastdds_large_frames.xml'):
        assert (share / f).is_file(), f
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'place_recognition').is_file()
    if (ROOT / 'models' / 'default' / 'model.json').is_file():
        assert (share / 'models' / 'default' / 'model.json').is_file()


def ros2_run(workspace: Path, exe: str, params: dict | None = None) -> NodeProcess:
    """What `ros2 run place_recognition <exe>` does: the installed executable, with the workspace sourced."""
    args = ' '.join(f'-p {k}:={v}' for k, v in (params or {}).items())
    script = (f'source {workspace}/install/setup.bash && '
              f'exec {workspace}/install/place_recognition/lib/place_recognition/{exe} --ros-args {args}')
    return NodeProcess(exe, executable=['bash', '-c', script + ' #'])


def test_installed_executables_run_from_the_install_space(workspace, live_model):
    out = subprocess.run(['bash', '-c', f'source {workspace}/install/setup.bash && '
                          f'{sys.executable} -c "import place_recognition; print(place_recognition.__file__)"'],
                         capture_output=True, text=True, timeout=60, cwd=workspace)
    assert str(workspace / 'install') in out.stdout, out.stdout + out.stderr
    nodes = [ros2_run(workspace, 'sift_node', {'model': live_model[1]}),
             ros2_run(workspace, 'place_node', {'model': live_model[1]})]
    try:
        for n in nodes:
            n.wait_ready()
    finally:
        codes = [n.stop() for n in nodes]
    assert codes == [0, 0], [n.output for n in nodes]
    assert live_model[0].identity in nodes[1].output


@pytest.mark.parametrize('exe', ['place_node', 'sift_node'])
def test_a_ctrl_c_while_the_installed_node_still_imports_ends_it_quietly(workspace, live_model, exe):
    """SIGINT in the first second, while the node's modules are imported (before rclpy takes SIGINT over), as a
    Ctrl-C in a terminal right after `ros2 run`: exit 0 and no KeyboardInterrupt traceback."""
    import signal
    import time
    proc = subprocess.Popen(['bash', '-c', f'source {workspace}/install/setup.bash && exec '
                             f'{workspace}/install/place_recognition/lib/place_recognition/{exe} --ros-args -p '
                             f'model:={live_model[1]}'], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:          # until bash has handed over to the node's own Python
        try:
            if exe in Path(f'/proc/{proc.pid}/cmdline').read_bytes().decode(errors='replace').split('\0')[1]:
                break
        except (OSError, IndexError):
            pass
        time.sleep(0.01)
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and 'Traceback' not in out, out


def test_installed_place_node_default_model(workspace):
    """... and its first start is quick: the install compiled the numba loops into the cache beside the installed
    code (a first start used to be silent for 13-33 s while it compiled them); the first line says what it loads."""
    from place_recognition.cues import compiled
    node = ros2_run(workspace, 'place_node')
    if (ROOT / 'models' / 'default' / 'model.json').is_file():
        node.wait_ready()
        assert node.stop() == 0
        assert 'model sha256:' in node.output and node.lines[0].endswith('share/place_recognition/models/default')
        assert 'loading model' in node.lines[0]
        if compiled.AVAILABLE:
            installed = next((workspace / 'install' / 'place_recognition' / 'lib').glob('python*/site-packages'))
            assert list((installed / 'place_recognition' / 'cues' / '__pycache__').glob('crfh_jit.*.nbi'))
            assert 'compiling the numba loops' not in node.output and 'numba loops compiled' not in node.output
    else:
        node.proc.wait(60)
        node.stop()
        assert node.proc.returncode == 1
        assert "no model: parameter 'model' is empty and no bundled model" in node.output


def test_launch_file_names_the_installed_executables_and_yaml(workspace, monkeypatch):
    calls = []

    class Recorder:
        def __init__(self, *args, **kwargs):
            calls.append((type(self).__name__, args, kwargs))

    def module(name, **attrs):
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, m)
        return m
    names = {n: type(n, (Recorder,), {}) for n in ('LaunchDescription', 'DeclareLaunchArgument',
                                                   'LaunchConfiguration', 'Node', 'SetEnvironmentVariable',
                                                   'IfCondition')}
    module('launch', LaunchDescription=names['LaunchDescription'])
    module('launch.actions', DeclareLaunchArgument=names['DeclareLaunchArgument'],
           SetEnvironmentVariable=names['SetEnvironmentVariable'])
    module('launch.conditions', IfCondition=names['IfCondition'])
    module('launch.substitutions', LaunchConfiguration=names['LaunchConfiguration'])
    module('launch_ros')
    module('launch_ros.actions', Node=names['Node'])
    share = workspace / 'install' / 'place_recognition' / 'share' / 'place_recognition'
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(workspace / 'install' / 'place_recognition'))
    spec = importlib.util.spec_from_file_location('launch_under_test', share / 'launch' / 'place_recognition.launch.py')
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    launch_file.generate_launch_description()
    nodes = [kw for kind, _, kw in calls if kind == 'Node']
    assert sorted(n['executable'] for n in nodes) == ['place_node', 'sift_node']
    lib = workspace / 'install' / 'place_recognition' / 'lib' / 'place_recognition'
    assert all(n['package'] == 'place_recognition' and (lib / n['executable']).is_file() for n in nodes)
    declared = {args[0]: kw for kind, args, kw in calls if kind == 'DeclareLaunchArgument'}
    assert Path(declared['params_file']['default_value']) == share / 'config' / 'place_recognition.yaml'
    assert (share / 'config' / 'place_recognition.yaml').is_file()
    # dds_profile:=true (off by default) points both Fast DDS variables at the installed profile
    assert declared['dds_profile']['default_value'] == 'false'
    env = {args[0]: (Path(args[1]), kw) for kind, args, kw in calls if kind == 'SetEnvironmentVariable'}
    assert set(env) == {'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'}
    for path, kw in env.values():
        assert path == share / 'config' / 'fastdds_large_frames.xml' and path.is_file()
        assert type(kw['condition']).__name__ == 'IfCondition'
    conditions = [args for kind, args, _ in calls if kind == 'IfCondition']
    assert conditions and all(type(a[0]).__name__ == 'LaunchConfiguration' for a in conditions)
    assert {a[0] for kind, a, _ in calls if kind == 'LaunchConfiguration'} >= {'dds_profile', 'params_file', 'image'}
