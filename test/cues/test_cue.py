"""The cue interface: both cues satisfy `Cue`; a class without the interface does not."""
import numpy as np
import pytest

from place_recognition.cues.cue import CUE_NAMES, Cue, make_cue, parse_cues


@pytest.mark.parametrize('name', CUE_NAMES)
def test_each_cue_satisfies_the_interface(name):
    cue = make_cue(name)
    assert isinstance(cue, Cue)
    assert cue.name == name


def test_an_object_missing_part_of_the_interface_is_not_a_cue():
    class HalfCue:
        name, kernel_name, bank_type = 'half', 'none', object

        def extract(self, image: np.ndarray):
            return image

    assert not isinstance(HalfCue(), Cue)


def test_unknown_cue_names_are_refused():
    with pytest.raises(ValueError, match='unknown cue'):
        make_cue('orb')
    with pytest.raises(ValueError, match='listed twice'):
        parse_cues('crfh,crfh')
