"""The public API: every name in `__all__` resolves to the object its module defines, imported lazily."""
import importlib
import subprocess
import sys

import pytest

import place_recognition


@pytest.mark.parametrize('name', place_recognition.__all__)
def test_every_public_name_resolves_to_its_module(name):
    module = importlib.import_module(place_recognition._EXPORTS[name])
    assert getattr(place_recognition, name) is getattr(module, name)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match='no_such_thing'):
        place_recognition.no_such_thing  # noqa: B018


def test_importing_the_package_loads_no_science():
    """`import place_recognition` (and its plumbing) must not pull in scikit-learn, OpenCV or the nodes."""
    code = ('import sys, place_recognition, place_recognition.util.jsonio; '
            'print(sorted(m for m in ("sklearn", "cv2", "rclpy", "scipy") if m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == '[]'
