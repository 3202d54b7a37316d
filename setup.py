"""ament_python package setup: serves both colcon (apt-installed ROS) and pip (the .venv of `make venv`)."""
import os
import subprocess
import sys
from glob import glob

from setuptools import find_packages, setup
from setuptools.command.install import install

PACKAGE = 'place_recognition'


class InstallWithCompiledLoops(install):
    """`setup.py install` (what `colcon build` runs), then the bundled model's frame path once from the installed
    code (`place_recognition.runtime.warm`), so that numba's cache beside it holds this CPU's compiled loops and
    the first start of a node does not spend tens of seconds compiling them. Skipped for a staged install (a
    wheel: built elsewhere, for another path); a failure only means the first start compiles them."""

    def run(self):
        super().run()
        model = os.path.join(self.install_data, 'share', PACKAGE, 'models', 'default')
        if self.root or not os.path.isfile(os.path.join(model, 'model.json')):
            return
        print('compiling the numba loops for this CPU into the cache beside the installed code (tens of seconds, '
              'once)', flush=True)
        lib = os.path.abspath(self.install_lib)
        path = os.pathsep.join(p for p in (lib, os.environ.get('PYTHONPATH')) if p)
        done = subprocess.run([sys.executable, '-m', f'{PACKAGE}.runtime.warm', model], cwd=lib,   # not the sources
                              env=dict(os.environ, PYTHONPATH=path))
        if done.returncode:
            print(f'warning: compiling the loops failed (exit {done.returncode}): the first start of a node compiles '
                  'them instead', flush=True)


def tree(root: str) -> list:
    """(install dir, files) pairs that mirror every folder below `root` into share/<package>/."""
    pairs = []
    for folder, _dirs, files in os.walk(root):
        if files:
            pairs.append((os.path.join('share', PACKAGE, folder),
                          [os.path.join(folder, f) for f in sorted(files)]))
    return pairs


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/launch', glob('launch/*.py')),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        *tree('models'),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    cmdclass={'install': InstallWithCompiledLoops},
    maintainer='place_recognition maintainers',
    maintainer_email='place-recognition@example.com',
    description='Confidence-based cue integration for visual place recognition (CRFH + SIFT, G-DAS).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'place-recognition = place_recognition.cli:main',
            'place_node = place_recognition.nodes.launcher:place_node',
            'sift_node = place_recognition.nodes.launcher:sift_node',
        ],
    },
)
