"""ament_python package setup: serves both colcon (apt-installed ROS) and pip (the .venv of `make venv`)."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'place_recognition'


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
    maintainer='place_recognition maintainers',
    maintainer_email='place-recognition@example.com',
    description='Confidence-based cue integration for visual place recognition (CRFH + SIFT, G-DAS).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'place-recognition = place_recognition.cli:main',
            'place_node = place_recognition.nodes.place_node:main',
            'sift_node = place_recognition.nodes.sift_node:main',
        ],
    },
)
