"""PlaceModel on disk: round trip, refusal to overwrite, and one clear ModelError per broken file."""
from __future__ import annotations

import json
import os
import pathlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from place_recognition.model.format import FORMAT, MANIFEST, VERSION, ModelError
from place_recognition.model.place_model import PlaceModel
from place_recognition.runtime.cascade import Cascade
from place_recognition.svm.multiclass import METHODS


@pytest.fixture(scope='module')
def saved(synth_model, tmp_path_factory) -> Path:
    """The synthetic model saved once; tests copy it before breaking it."""
    folder = tmp_path_factory.mktemp('saved') / 'model'
    assert synth_model.save(folder) == folder
    return folder


@pytest.fixture
def copy(saved, tmp_path) -> Path:
    dst = tmp_path / 'models' / 'm'
    shutil.copytree(saved, dst)
    return dst


def read_manifest(folder: Path) -> dict:
    return json.loads((folder / MANIFEST).read_text())


def write_manifest(folder: Path, manifest) -> None:
    (folder / MANIFEST).write_text(json.dumps(manifest))


def edit_npz(path: Path, **changes) -> None:
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    np.savez(path, **arrays)


def load_error(folder) -> str:
    with pytest.raises(ModelError) as info:
        PlaceModel.load(folder)
    message = str(info.value)
    assert '\n' not in message
    return message


# --------------------------------------------------------------------------- round trip
def test_saved_folder_layout(saved):
    assert sorted(os.listdir(saved)) == ['crfh.npz', MANIFEST, 'sift.npz']
    manifest = read_manifest(saved)
    assert manifest['format'] == FORMAT and manifest['version'] == VERSION
    assert [c['name'] for c in manifest['cues']] == ['crfh', 'sift']
    assert [c['arrays'] for c in manifest['cues']] == ['crfh.npz', 'sift.npz']
    for name in ('crfh.npz', 'sift.npz'):
        with np.load(saved / name, allow_pickle=False) as data:      # no object arrays were written
            for k in data.files:
                assert data[k].dtype != object
    # no temporary folder left next to the model
    assert os.listdir(saved.parent) == ['model']


def test_round_trip_arrays_and_fields(synth_model, saved):
    loaded = PlaceModel.load(saved)
    assert loaded.places == synth_model.places
    assert loaded.cue_names == synth_model.cue_names == ['crfh', 'sift']
    assert loaded.weights == synth_model.weights
    assert loaded.tau == synth_model.tau
    assert loaded.default_method == synth_model.default_method
    assert loaded.training['n_train'] == synth_model.training['n_train']
    assert loaded.training['frames_per_place'] == synth_model.training['frames_per_place']
    for a, b in zip(synth_model.cues, loaded.cues):
        assert a.name == b.name and a.config == b.config
        assert b.svm.C == a.svm.C and b.svm.gamma == a.svm.gamma and b.svm.n_classes_ == a.svm.n_classes_
        for attr in ('coef_', 'intercept_', 'support_', 'pairs_', 'dhat_'):
            np.testing.assert_array_equal(getattr(b.svm, attr), getattr(a.svm, attr))
        np.testing.assert_array_equal(b.dhat_oof, a.dhat_oof)
        arrays_a, arrays_b = a.support_bank.to_arrays(''), b.support_bank.to_arrays('')
        assert arrays_a.keys() == arrays_b.keys()
        for k in arrays_a:
            np.testing.assert_array_equal(arrays_b[k], arrays_a[k])
            assert arrays_b[k].dtype == arrays_a[k].dtype


def test_round_trip_identical_decisions(synth_model, saved, synth_test_frames):
    loaded = PlaceModel.load(saved)
    images = [img for _, img in synth_test_frames]
    for a, b in zip(synth_model.cues, loaded.cues):
        feats = [a.cue.extract(img) for img in images]
        fa, fb = a.decision(feats), b.decision(feats)
        np.testing.assert_array_equal(fa[0], fb[0])
        np.testing.assert_array_equal(fa[1], fb[1])
    for method in METHODS:
        for tau in (0.05, np.inf):
            ra, rb = Cascade(synth_model, method, tau), Cascade(loaded, method, tau)
            for img in images[:4]:
                x, y = ra.run(img), rb.run(img)
                assert (x.label, x.confidence, x.cues, x.ranking) == (y.label, y.confidence, y.cues, y.ranking)


# --------------------------------------------------------------------------- saving
def test_refuses_to_overwrite_non_empty_folder(synth_model, tmp_path):
    folder = tmp_path / 'm'
    folder.mkdir()
    (folder / 'notes.txt').write_text('precious')
    with pytest.raises(ModelError) as info:
        synth_model.save(folder)
    assert str(folder) in str(info.value)
    assert os.listdir(folder) == ['notes.txt']
    assert (folder / 'notes.txt').read_text() == 'precious'
    assert os.listdir(tmp_path) == ['m']          # no temporary folder left behind


def test_refuses_to_overwrite_existing_model_and_leaves_it(synth_model, copy):
    before = {p: (copy / p).read_bytes() for p in os.listdir(copy)}
    with pytest.raises(ModelError):
        synth_model.save(copy)
    assert {p: (copy / p).read_bytes() for p in os.listdir(copy)} == before


def test_overwrite_true_replaces_folder(synth_model, copy):
    (copy / 'stale.npz').write_bytes(b'old arrays of an earlier model')
    manifest = read_manifest(copy)
    manifest['places'] = ['x', 'y']
    write_manifest(copy, manifest)
    assert synth_model.save(copy, overwrite=True) == copy
    assert sorted(os.listdir(copy)) == ['crfh.npz', MANIFEST, 'sift.npz']
    assert PlaceModel.load(copy).places == synth_model.places
    assert sorted(os.listdir(copy.parent)) == ['m']


def test_overwrite_replaces_only_a_model_folder(synth_model, copy, tmp_path, monkeypatch):
    """--overwrite never empties a folder of the user's own files, the current folder or a symlink's target."""
    (copy / 'notes.txt').write_text('precious')
    before = {p: (copy / p).read_bytes() for p in os.listdir(copy)}
    with pytest.raises(ModelError, match="is not a model folder .it holds 'notes.txt'."):
        synth_model.save(copy, overwrite=True)
    assert {p: (copy / p).read_bytes() for p in os.listdir(copy)} == before
    data = tmp_path / 'images'
    (data / 'room1').mkdir(parents=True)
    (data / 'room1' / 'a.png').write_bytes(b'png')
    with pytest.raises(ModelError, match="it holds 'room1'"):
        synth_model.save(data, overwrite=True)
    fake = tmp_path / 'fake'
    fake.mkdir()
    (fake / MANIFEST).write_text('{"format": "something else"}')
    with pytest.raises(ModelError, match='no place_recognition.model model.json'):
        synth_model.save(fake, overwrite=True)
    link = tmp_path / 'link'
    link.symlink_to(copy)
    with pytest.raises(ModelError, match='symbolic link'):
        synth_model.save(link, overwrite=True)
    monkeypatch.chdir(data / 'room1')
    for here in ('.', '..', ''):
        with pytest.raises(ModelError, match='current folder or one above it'):
            synth_model.save(here, overwrite=True)
    assert (data / 'room1' / 'a.png').read_bytes() == b'png'
    assert {p: (copy / p).read_bytes() for p in os.listdir(copy)} == before


def test_save_into_empty_existing_folder_and_new_nested_folder(synth_model, tmp_path):
    empty = tmp_path / 'empty'
    empty.mkdir()
    synth_model.save(empty)
    assert PlaceModel.load(empty).places == synth_model.places
    nested = tmp_path / 'a' / 'b' / 'model'
    synth_model.save(nested)
    assert PlaceModel.load(nested).cue_names == ['crfh', 'sift']


def test_save_refuses_a_file(synth_model, tmp_path):
    target = tmp_path / 'file'
    target.write_text('x')
    with pytest.raises(ModelError):
        synth_model.save(target, overwrite=True)
    assert target.read_text() == 'x'


# --------------------------------------------------------------------------- load errors
def test_missing_folder(tmp_path):
    folder = tmp_path / 'nope'
    assert str(folder) in load_error(folder)


def test_missing_manifest(copy):
    (copy / MANIFEST).unlink()
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('text', ['{"format": "place_recognition.model", ', '', 'not json at all', '\xff\xfe'])
def test_invalid_json(copy, text):
    (copy / MANIFEST).write_text(text, encoding='latin-1')
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('manifest', [[1, 2], 'a string', 3, None])
def test_manifest_not_an_object(copy, manifest):
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('fmt', ['something.else', None, 1])
def test_wrong_format_field(copy, fmt):
    manifest = read_manifest(copy)
    manifest['format'] = fmt
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and 'format' in message


def test_missing_format_field(copy):
    manifest = read_manifest(copy)
    del manifest['format']
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('version', [2, 0, '1', None])
def test_wrong_version(copy, version):
    manifest = read_manifest(copy)
    manifest['version'] = version
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and 'version' in message


def test_missing_npz(copy):
    (copy / 'sift.npz').unlink()
    message = load_error(copy)
    assert str(copy / 'sift.npz') in message and 'missing' in message


def test_corrupted_npz(copy):
    (copy / 'crfh.npz').write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    assert str(copy / 'crfh.npz') in load_error(copy)


def test_truncated_npz(copy):
    data = (copy / 'sift.npz').read_bytes()
    (copy / 'sift.npz').write_bytes(data[:len(data) // 2])
    assert str(copy / 'sift.npz') in load_error(copy)


class _Payload:
    """Unpickling this touches a marker file: it must never happen while loading a model."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return pathlib.Path.touch, (pathlib.Path(self.marker),)


def test_npz_with_object_array_is_refused_without_unpickling(copy, tmp_path):
    marker = tmp_path / 'unpickled'
    obj = np.empty(1, dtype=object)
    obj[0] = _Payload(str(marker))
    edit_npz(copy / 'crfh.npz', coef=obj)
    message = load_error(copy)
    assert str(copy / 'crfh.npz') in message
    assert not marker.exists()


def test_npz_missing_array(copy):
    edit_npz(copy / 'crfh.npz', dhat_oof=None)
    message = load_error(copy)
    assert str(copy / 'crfh.npz') in message and 'dhat_oof' in message


def _shape_cases():
    # (array name, function of the original array -> broken array)
    return [
        ('coef', lambda a: a[:, :-1]),
        ('coef', lambda a: a[:-1]),
        ('coef', lambda a: a.ravel()),
        ('intercept', lambda a: np.append(a, 0.0)),
        ('intercept', lambda a: a[None, :]),
        ('dhat', lambda a: a[:2]),
        ('dhat_oof', lambda a: np.append(a, 1.0)),
        ('pairs', lambda a: a[::-1]),
        ('pairs', lambda a: a[:, ::-1]),
        ('pairs', lambda a: a[:-1]),
        ('pairs', lambda a: a.ravel()),
        ('support_index', lambda a: a[:-1]),
        ('coef', lambda a: np.where(np.arange(a.size).reshape(a.shape) == 0, np.nan, a)),
        ('intercept', lambda a: np.full_like(a, np.inf)),
        ('dhat', lambda a: np.full_like(a, np.nan)),
    ]


@pytest.mark.parametrize('cue', ['crfh', 'sift'])
@pytest.mark.parametrize('case', range(len(_shape_cases())))
def test_wrong_shapes_or_values(copy, cue, case):
    name, breaker = _shape_cases()[case]
    path = copy / f'{cue}.npz'
    with np.load(path, allow_pickle=False) as data:
        original = data[name]
    edit_npz(path, **{name: breaker(original)})
    assert str(path) in load_error(copy)


@pytest.mark.parametrize('cue, name, breaker', [
    ('crfh', 'support_offsets', lambda a: a[:-1]),
    ('crfh', 'support_offsets', lambda a: a + 1),
    ('crfh', 'support_values', lambda a: -a),
    ('crfh', 'support_keys', lambda a: a[:-1]),
    ('sift', 'support_offsets', lambda a: a[::-1]),
    ('sift', 'support_descriptors', lambda a: a[:-1]),
])
def test_broken_support_bank(copy, cue, name, breaker):
    path = copy / f'{cue}.npz'
    with np.load(path, allow_pickle=False) as data:
        original = data[name]
    edit_npz(path, **{name: breaker(original)})
    assert str(path) in load_error(copy)


def test_cues_disagree_on_places(copy):
    manifest = read_manifest(copy)
    manifest['cues'][1]['places'] = manifest['places'][::-1]
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and 'sift' in message


def test_model_places_differ_from_arrays(copy):
    # Four places in the manifest (and cue entries) but arrays for three: shapes no longer fit.
    manifest = read_manifest(copy)
    places = manifest['places'] + ['delta']
    manifest['places'] = places
    for c in manifest['cues']:
        c['places'] = places
    write_manifest(copy, manifest)
    assert str(copy / 'crfh.npz') in load_error(copy)


@pytest.mark.parametrize('places', [['only'], ['a', 'a', 'b']])
def test_bad_place_lists(copy, places):
    manifest = read_manifest(copy)
    manifest['places'] = places
    for c in manifest['cues']:
        c['places'] = places
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('key', ['weights', 'tau'])
@pytest.mark.parametrize('method', METHODS)
def test_missing_weights_or_tau_for_a_method(copy, method, key):
    manifest = read_manifest(copy)
    del manifest[key][method]
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and repr(method) in message


@pytest.mark.parametrize('weights', [[1.0, 0.0], [1.0, -2.0], [0.0, 1.0], [1.0], [1.0, 1.0, 1.0], ['a', 1.0]])
def test_bad_weights(copy, weights):
    manifest = read_manifest(copy)
    manifest['weights']['oaa'] = weights
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('arrays', ['../x.npz', '../m/crfh.npz', 'sub/crfh.npz', '/ABS/crfh.npz'])
def test_arrays_path_must_stay_in_folder(copy, arrays):
    # a perfectly valid npz is placed where the path points, so only the path check can refuse it
    shutil.copy(copy / 'crfh.npz', copy.parent / 'x.npz')
    (copy / 'sub').mkdir()
    shutil.copy(copy / 'crfh.npz', copy / 'sub' / 'crfh.npz')
    manifest = read_manifest(copy)
    manifest['cues'][0]['arrays'] = arrays.replace('/ABS', str(copy))
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and 'crfh' in message


def test_unknown_cue_and_duplicate_cue(copy):
    manifest = read_manifest(copy)
    manifest['cues'][0]['name'] = 'colour'
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)
    manifest['cues'][0] = dict(manifest['cues'][1])
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and 'twice' in message


@pytest.mark.parametrize('config', [{'detector': 'bogus'}, {'max_points': 0}, {'no_such_option': 1},
                                    {'layers': 3}, {'octaves': 0}])
def test_bad_cue_config(copy, config):
    manifest = read_manifest(copy)
    manifest['cues'][1]['config'] = config
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('key', ['places', 'weights', 'tau', 'cues', 'default_method'])
def test_missing_manifest_keys(copy, key):
    manifest = read_manifest(copy)
    del manifest[key]
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('field, value', [('cues', []), ('cues', 5), ('cues', ['crfh']), ('default_method', 'votes'),
                                          ('places', 5), ('weights', {'oao': 5}), ('tau', {'oao': 'x'}),
                                          ('weights', [1, 2]), ('tau', [0.1]), ('training', [1, 2]),
                                          ('training', 5)])
def test_malformed_manifest_values(copy, field, value):
    manifest = read_manifest(copy)
    manifest[field] = value
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('key', ['name', 'config', 'C', 'gamma', 'arrays'])
def test_malformed_cue_entry(copy, key):
    manifest = read_manifest(copy)
    del manifest['cues'][0][key]
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('entry', ['crfh', 5, ['crfh'], None])
def test_cue_entry_not_an_object(copy, entry):
    manifest = read_manifest(copy)
    manifest['cues'][0] = entry
    write_manifest(copy, manifest)
    assert str(copy / MANIFEST) in load_error(copy)


@pytest.mark.parametrize('cue, name', [('crfh', 'coef'), ('crfh', 'dhat'), ('sift', 'intercept'),
                                       ('crfh', 'support_values'), ('sift', 'support_descriptors')])
def test_npz_array_of_strings(copy, cue, name):
    path = copy / f'{cue}.npz'
    with np.load(path, allow_pickle=False) as data:
        shape = data[name].shape
    edit_npz(path, **{name: np.full(shape, 'x')})
    assert str(path) in load_error(copy)


def test_support_descriptors_of_wrong_width(copy):
    path = copy / 'sift.npz'
    with np.load(path, allow_pickle=False) as data:
        desc = data['support_descriptors']
    edit_npz(path, support_descriptors=np.ascontiguousarray(desc[:, :64]))
    assert str(path) in load_error(copy)


def test_identity_is_a_content_hash_shared_by_save_and_load(synth_model, tmp_path):
    first = tmp_path / 'a'
    synth_model.save(first)
    ident = synth_model.identity
    assert ident.startswith('sha256:') and len(ident) == len('sha256:') + 16
    assert PlaceModel.load(first).identity == ident
    copy = tmp_path / 'copy'
    shutil.copytree(first, copy)
    assert PlaceModel.load(copy).identity == ident          # same content elsewhere: same model
    manifest = json.loads((copy / 'model.json').read_text())
    manifest['tau']['moaa'] = manifest['tau']['moaa'] + 0.125
    (copy / 'model.json').write_text(json.dumps(manifest))
    assert PlaceModel.load(copy).identity != ident          # any edit: another model


# --------------------------------------------------------------------------- issue 10
def _strict(text: str):
    """json.loads that rejects NaN/Infinity, as JSON.parse does."""
    def refuse(name):
        raise ValueError(f'not JSON: {name}')
    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize('mask', [0o022, 0o027])
def test_model_folder_follows_the_umask(synth_model, tmp_path, mask):
    """mkdtemp makes 0700 folders; a model must be readable as the user's umask allows (item 11)."""
    old = os.umask(mask)
    try:
        folder = synth_model.save(tmp_path / f'model_{mask:o}')
    finally:
        os.umask(old)
    assert folder.stat().st_mode & 0o777 == 0o777 & ~mask
    for f in folder.iterdir():
        assert f.stat().st_mode & 0o777 == 0o666 & ~mask


def test_manifest_is_strict_json_and_infinite_tau_round_trips(synth_model, tmp_path):
    """tau = inf (always use every cue) is written as null, not the non-JSON `Infinity` (item 5)."""
    import dataclasses
    model = dataclasses.replace(synth_model, tau={**synth_model.tau, 'oaa': float('inf')},
                                training={**synth_model.training, 'some_rate': float('nan')})
    folder = model.save(tmp_path / 'inf')
    manifest = _strict((folder / MANIFEST).read_text())
    assert manifest['tau']['oaa'] is None and manifest['training']['some_rate'] is None
    assert PlaceModel.load(folder).tau['oaa'] == float('inf')
    bad = dataclasses.replace(synth_model, tau={**synth_model.tau, 'oaa': float('nan')})
    with pytest.raises(ModelError, match='tau is not a number'):
        bad.save(tmp_path / 'nan')
    assert not (tmp_path / 'nan').exists()


def test_unusable_method_recorded_and_refused(copy):
    """training.methods_unusable survives a round trip; the cascade refuses such a method (item 1)."""
    manifest = read_manifest(copy)
    manifest['training']['methods_unusable'] = {'moaa-oof': 'crfh: too few frames'}
    write_manifest(copy, manifest)
    model = PlaceModel.load(copy)
    assert model.methods_unusable == {'moaa-oof': 'crfh: too few frames'}
    with pytest.raises(ModelError, match='method moaa-oof is not usable with this model: crfh: too few frames'):
        Cascade(model, method='moaa-oof')
    Cascade(model, method='moaa')
    manifest['default_method'] = 'moaa-oof'
    write_manifest(copy, manifest)
    assert 'default method moaa-oof is marked not usable' in load_error(copy)


def test_save_messages_name_no_cli_option(synth_model, tmp_path):
    (tmp_path / 'file').write_text('x')
    with pytest.raises(ModelError) as info:
        synth_model.save(tmp_path / 'file')
    assert '--out' not in str(info.value)


def test_per_frame_evaluate_uses_the_fast_layout(synth_model, synth_test_frames, monkeypatch):
    """The per-frame path (cascade, nodes, scoring) takes its kernel row from the support-vector layout
    built at load time, never from a fresh pairwise kernel (which costs ten times as much on a big model),
    and its similarity is the largest value of that same row."""
    _, image = synth_test_frames[0]
    features = {c.name: c.cue.extract(image) for c in synth_model.cues}
    expected = {c.name: c.decision([features[c.name]]) for c in synth_model.cues}
    rows = {c.name: c.layout.kernel(c.cue.bank([features[c.name]]), c.svm.gamma) for c in synth_model.cues}
    for c in synth_model.cues:
        monkeypatch.setattr(c.cue, 'pairwise', lambda *a, **k: pytest.fail('per-frame path built a pairwise kernel'))
    for c in synth_model.cues:
        out = c.evaluate(features[c.name])
        np.testing.assert_allclose(out.f_oaa, expected[c.name][0][0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out.f_oao, expected[c.name][1][0], rtol=1e-12, atol=1e-12)
        assert out.similarity == pytest.approx(float(rows[c.name].max()))


# --------------------------------------------------------------------------- every field checked on load
@pytest.mark.parametrize('value', [['moaa'], 'moaa', 5, {'moaa': 5}, {'moaa': ''}, {'votes': 'why'}])
def test_methods_unusable_of_the_wrong_type_is_one_model_error(copy, value):
    manifest = read_manifest(copy)
    manifest['training']['methods_unusable'] = value
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and 'methods_unusable' in message


@pytest.mark.parametrize('value', ['abc', [1, 2], {'a': 'b'}])
def test_frame_digests_of_the_wrong_type_is_one_model_error(copy, value):
    manifest = read_manifest(copy)
    manifest['training']['frame_digests'] = value
    write_manifest(copy, manifest)
    assert 'frame_digests' in load_error(copy)


def _manifest_paths(doc, prefix=()):
    """Every path into the manifest that loading reads (the training facts only where they are used)."""
    if prefix[:1] == ('training',) and prefix[1:2] not in ((), ('methods_unusable',), ('frame_digests',)):
        return
    yield prefix
    if isinstance(doc, dict):
        for key, value in doc.items():
            yield from _manifest_paths(value, prefix + (key,))
    elif isinstance(doc, list) and doc:           # lists hold items of one kind: the first stands for all
        yield from _manifest_paths(doc[0], prefix + (0,))


def test_any_field_of_the_wrong_type_is_one_model_error_or_a_usable_model(saved, tmp_path, synth_test_frames,
                                                                         monkeypatch):
    """Every field replaced by values of other types (and NaN, inf, negative): loading either refuses it
    in one ModelError line or gives a model that classifies with finite answers (no traceback later).

    The cues' arrays and the test image do not change here, so a cue built once from the same checked
    entry, and its feature of the image, are reused (building the layouts and extracting are most of the time).
    """
    from place_recognition.cues.cue import CRFHCue, SIFTCue
    from place_recognition.runtime.streaming import StreamingCascade, StreamOptions
    built, features = {}, {}
    real = PlaceModel._load_cue

    def load_cue(folder, manifest_path, entry, places):
        key = json.dumps([entry, places], sort_keys=True)
        if key not in built:
            built[key] = real(folder, manifest_path, entry, places)
        return built[key]
    monkeypatch.setattr(PlaceModel, '_load_cue', staticmethod(load_cue))
    for cls in (CRFHCue, SIFTCue):
        def extract(self, image, _real=cls.extract):
            key = (self.name, json.dumps(self.config(), sort_keys=True))
            if key not in features:
                features[key] = _real(self, image)
            return features[key]
        monkeypatch.setattr(cls, 'extract', extract)
    folder = tmp_path / 'm'
    shutil.copytree(saved, folder)
    base = read_manifest(saved)
    image = synth_test_frames[0][1]
    for path in list(_manifest_paths(base))[1:]:
        for value in (None, 'x', [1], {'a': 1}, float('nan'), float('inf'), -1):
            manifest = json.loads(json.dumps(base))
            parent = manifest
            for key in path[:-1]:
                parent = parent[key]
            parent[path[-1]] = value
            (folder / MANIFEST).write_text(json.dumps(manifest))
            try:
                model = PlaceModel.load(folder)
            except ModelError as e:
                assert '\n' not in str(e)
                continue
            with np.errstate(all='raise'):
                methods = [m for m in METHODS if m in path] or [model.default_method]   # what the change touches
                for method in set(methods) - set(model.methods_unusable):
                    cascade = Cascade(model, method=method)
                    assert np.isfinite(cascade.run(image).confidence), (path, value)
                    if model.calibration.temporal:
                        run = StreamingCascade.from_model(model, StreamOptions(method))
                        for i in range(2):
                            posterior = run.run(image, i / model.calibration.fps).filtered['posterior']
                            assert np.isfinite(posterior), (path, value)


@pytest.mark.parametrize('key', ['gamma', 'C'])
@pytest.mark.parametrize('value', [float('nan'), float('inf'), 0.0, -1.0, '2.5', True])
def test_kernel_parameters_must_be_finite_positive_numbers(copy, key, value):
    manifest = read_manifest(copy)
    manifest['cues'][0][key] = value
    write_manifest(copy, manifest)
    message = load_error(copy)
    assert str(copy / MANIFEST) in message and key in message


def test_gamma_far_beyond_any_cross_validation_grid_is_refused(copy):
    manifest = read_manifest(copy)
    manifest['cues'][1]['gamma'] = 1e300
    write_manifest(copy, manifest)
    assert 'gamma' in load_error(copy)


def _edit_array(folder: Path, cue: str, name: str, change) -> Path:
    path = folder / f'{cue}.npz'
    with np.load(path, allow_pickle=False) as data:
        original = data[name]
    edit_npz(path, **{name: change(original.copy())})
    return path


def test_support_keys_not_ascending_within_a_histogram_are_refused(copy):
    with np.load(copy / 'crfh.npz', allow_pickle=False) as data:
        a, b = data['support_offsets'][2:4]

    def swap(keys):
        keys[a], keys[a + 1] = keys[a + 1], keys[a]
        return keys
    path = _edit_array(copy, 'crfh', 'support_keys', swap)
    message = load_error(copy)
    assert str(path) in message and 'keys of histogram 2 are not strictly ascending' in message


def test_support_keys_may_fall_between_histograms(copy):
    """Keys restart at each histogram: only the order within one histogram is checked."""
    with np.load(copy / 'crfh.npz', allow_pickle=False) as data:
        keys, offsets = data['support_keys'], data['support_offsets']
    assert np.any(np.diff(keys)[offsets[1:-1] - 1] <= 0)      # the saved model has such steps
    PlaceModel.load(copy)


@pytest.mark.parametrize('cue, name, change, fragment', [
    ('crfh', 'support_keys', lambda a: a.astype(np.float64) + 0.5, 'support_keys must hold integers'),
    ('crfh', 'support_offsets', lambda a: a.astype(np.float32), 'support_offsets must hold integers'),
    ('crfh', 'pairs', lambda a: a.astype(np.float64), 'pairs must hold integers'),
    ('crfh', 'coef', lambda a: a.astype(np.int64), 'coef must hold floating-point'),
    ('sift', 'support_labels', lambda a: a.astype(bool), 'support_labels must hold integers'),
    ('crfh', 'coef', lambda a: a.astype(np.complex128), 'coef must hold floating-point'),
    ('crfh', 'support_index', lambda a: a[::-1].copy(), 'support_index must hold strictly ascending'),
    ('crfh', 'support_index', lambda a: a - a[0] - 1, 'support_index must hold strictly ascending'),
    ('crfh', 'support_values', lambda a: a * 2, 'not normalised'),
    ('sift', 'support_descriptors', lambda a: a * 3, 'unit length'),
])
def test_arrays_of_the_wrong_dtype_or_breaking_their_invariants(copy, cue, name, change, fragment):
    path = _edit_array(copy, cue, name, change)
    message = load_error(copy)
    assert str(path) in message and fragment in message


def test_empty_support_histogram_is_refused(copy):
    with np.load(copy / 'crfh.npz', allow_pickle=False) as data:
        offsets, keys, values = data['support_offsets'], data['support_keys'], data['support_values']
    a, b = offsets[1], offsets[2]          # drop histogram 1's entries: it becomes empty
    edit_npz(copy / 'crfh.npz', support_keys=np.delete(keys, np.s_[a:b]), support_values=np.delete(values, np.s_[a:b]),
             support_offsets=np.concatenate([offsets[:2], offsets[2:] - (b - a)]))
    assert 'support histogram 1 is empty' in load_error(copy)


def test_n_support_must_match_the_arrays(copy):
    manifest = read_manifest(copy)
    manifest['cues'][0]['n_support'] += 1
    write_manifest(copy, manifest)
    assert 'support vectors, but the manifest says' in load_error(copy)


@pytest.mark.parametrize('name', ['crfh.npz', MANIFEST])
def test_fifo_in_a_model_folder_is_refused_without_opening_it(copy, name, within):
    """A FIFO would block open() until a writer comes: it must be refused from its type alone."""
    (copy / name).unlink()
    os.mkfifo(copy / name)
    with pytest.raises(ModelError) as info:
        within(20, PlaceModel.load, copy)
    message = str(info.value)
    assert '\n' not in message and str(copy / name) in message and 'FIFO' in message


def test_a_device_as_arrays_is_refused(copy):
    (copy / 'sift.npz').unlink()
    os.symlink('/dev/zero', copy / 'sift.npz')
    assert 'a device, not a regular file' in load_error(copy)
