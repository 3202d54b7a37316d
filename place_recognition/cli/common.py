"""What the commands of `place-recognition` share: the error policy, path checks, output and option groups.

User mistakes end with one `place-recognition: error: ...` line on stderr and a non-zero exit, never a
traceback (set PLACE_RECOGNITION_DEBUG=1 to see one): a command raises `UsageError` (or the library's
ValueError / OSError) and `cli.main` prints its first line.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from place_recognition.evaluation.report_files import TITLES
from place_recognition.util import jsonio
from place_recognition.util.files import report_folder_problem

PROG = 'place-recognition'


class UsageError(ValueError):
    """A mistake in what the user asked for (exit code 2): a bad value, as the library's ValueErrors are."""


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error (the usage block is what --help is for)."""

    def error(self, message: str):
        self.exit(2, f'{self.prog}: error: {message} (see {self.prog} --help)\n')


@contextlib.contextmanager
def named_options(option_of_field: dict[str, str]):
    """Around the library call that takes a command's options: an `InvalidOption` it raises (the library
    checks every value where it enters) becomes a UsageError naming the command's option, e.g. `--tau`."""
    from place_recognition.util.checks import InvalidOption
    try:
        yield
    except InvalidOption as e:
        raise UsageError(f'{option_of_field.get(e.name, e.name)} {e.problem}') from None


def progress(args: argparse.Namespace) -> bool:
    """Show progress unless --quiet: a bar on a terminal, a line every few seconds otherwise (progress.py)."""
    return not getattr(args, 'quiet', False)


def warn(message: str) -> None:
    """One `place-recognition: warning: ...` line on stderr."""
    print(f'{PROG}: warning: {message}', file=sys.stderr)


def read_image(path: str):
    """The image at `path` (BGR), or a UsageError saying why it cannot be read."""
    from place_recognition.data.images import ImageFileError, read_image_file
    if not path:
        raise UsageError('no image path given (an empty argument)')
    if Path(path).is_dir():
        raise UsageError(f'{path}: is a folder, not an image file')
    if not Path(path).exists():
        raise UsageError(f'{path}: no such image file')
    try:
        return read_image_file(path)        # also refuses a FIFO and a truncated JPEG
    except ImageFileError as e:
        raise UsageError(str(e)) from None


def number(text: str, kind, what: str):
    """Parse a numeric option ourselves so a typo is one error line, not argparse's usage block."""
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise UsageError(f'{what} must be {"a whole number" if kind is int else "a number"}, got {text!r}') from None


# --------------------------------------------------------------------------- data sets
def add_dataset_options(q: argparse.ArgumentParser) -> None:
    """The options of a command that reads a bag data set."""
    q.add_argument('--image-topic', help='bag data sets: the image topic (default: the only one)')
    q.add_argument('--label-topic', help='bag data sets: std_msgs/String label topic (default: the only one)')
    q.add_argument('--labels', help='bag data sets: CSV of start_sec,end_sec,label instead of a label topic')
    q.add_argument('--labels-relative', action='store_true',
                   help="with --labels: the CSV's times count from the bag's first frame stamp")


def load_dataset(args: argparse.Namespace, spec: str):
    """The labelled data set `spec` (folder, list file or bag, with the bag options of `args`)."""
    from place_recognition.data.load import load_dataset as load
    return load(spec, image_topic=getattr(args, 'image_topic', None),
                label_topic=getattr(args, 'label_topic', None), labels_csv=getattr(args, 'labels', None),
                labels_relative=getattr(args, 'labels_relative', False))


def blocks(text: str) -> list[int]:
    """'0,2,4' -> [0, 2, 4] (the blocks options of experiment and bench)."""
    try:
        found = [int(t) for t in text.split(',') if t.strip()]
    except ValueError:
        raise UsageError(f'blocks must be comma-separated integers, got {text!r}') from None
    if not found or min(found) < 0:
        raise UsageError(f'blocks must be non-negative integers, got {text!r}')
    return found


def check_block_size(args: argparse.Namespace) -> None:
    if args.block_size < 1:
        raise UsageError(f'--block-size must be >= 1, got {args.block_size}')


# --------------------------------------------------------------------------- outputs
def add_output_options(q: argparse.ArgumentParser) -> None:
    """--json, --overwrite and --quiet of the commands that write results."""
    q.add_argument('--json', help='write every number to this JSON file')
    q.add_argument('--overwrite', action='store_true', help='replace an existing report/JSON')
    q.add_argument('--quiet', action='store_true', help='no progress bars')


def check_writable(path: Path, option: str) -> None:
    """The folder that will hold `path` exists or can be created there, and is writable."""
    ancestor = path if path.exists() else path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir() and ancestor != path:
        raise UsageError(f'{option} {path}: {ancestor} is not a folder')
    target = ancestor if ancestor.is_dir() else path
    if not os.access(target, os.W_OK | (os.X_OK if target.is_dir() else 0)) or not _can_write(target):
        raise UsageError(f'{option} {path}: {target} is not writable')


def _can_write(target: Path) -> bool:
    """Whether a file can really be made in the folder `target` (or the file `target` opened to append): the
    permission bits say yes to root everywhere, also in /proc or /sys, where writing fails only at the end."""
    import tempfile
    try:
        if target.is_dir():
            with tempfile.NamedTemporaryFile(dir=target, prefix='.place_recognition-probe-'):
                pass
        else:
            with open(target, 'ab'):
                pass
    except OSError:
        return False
    return True


def check_out(path: str, overwrite: bool, option: str = '--out') -> None:
    """A model folder may be written at `path` (checked before any work)."""
    from place_recognition.model.format import ModelError, check_model_out
    out = Path(path)
    try:
        check_model_out(out, overwrite)
    except ModelError as e:
        raise UsageError(f'{option} {e}') from None
    check_writable(out, option)


INPUT_OPTIONS = {'model': 'the model', 'compare_model': '--compare-model', 'dataset': 'the data set',
                 'train': '--train', 'test': '--test', 'unknown': '--unknown', 'bag': 'the bag', 'labels': '--labels'}


DATASET_OPTIONS = ('dataset', 'train', 'test', 'unknown')


def _scanned_folders(spec: Path) -> set[Path]:
    """The real folders a data set read by scanning takes every image of: a folder of place folders (its root, and
    the real folders below it the scan follows links into) or a plain folder of images. Empty for a bag, a list
    file and a folder holding `places.lst` (read through that list): they never take a file they do not name."""
    from place_recognition.data.dataset import DatasetError
    from place_recognition.data.load import FOLDER_LIST, load_dataset
    if not spec.is_dir() or (spec / 'metadata.yaml').is_file() or (spec / FOLDER_LIST).is_file():
        return set()
    try:
        data = load_dataset(str(spec))
    except (DatasetError, OSError, ValueError):
        return {spec}                     # e.g. a plain folder of images (--unknown)
    return {spec} | {Path(p).resolve().parent for p in data._paths or ()}


def _saved_folder(target: Path) -> str | None:
    """What the user saved that `target` lies in or is: a model folder of this package or a rosbag2 bag (None:
    neither)."""
    import json

    from place_recognition.model.format import FORMAT as MODEL_FORMAT
    from place_recognition.model.format import MANIFEST
    for folder in (target, *target.parents):
        try:
            if 'rosbag2_bagfile_information' in (folder / 'metadata.yaml').read_text(errors='replace'):
                return f'the bag {folder}'
        except OSError:
            pass
        try:
            if json.loads((folder / MANIFEST).read_text()).get('format') == MODEL_FORMAT:
                return f'the model folder {folder}'
        except (OSError, ValueError, AttributeError):
            pass
    return None


def _not_an_input(args: argparse.Namespace, out: Path, option: str) -> None:
    """An output must not be one of the command's inputs, nor inside a model or bag folder, nor among the images
    of a data set the command reads (a report's plots in a place folder would become frames of that place)."""
    target = out.resolve()
    for name, what in INPUT_OPTIONS.items():
        given = getattr(args, name, None)
        if not isinstance(given, str) or not given:
            continue
        source = Path(given).resolve()
        inside = source.is_dir() and (name in ('model', 'compare_model', 'bag') or (source / 'metadata.yaml').is_file())
        if target == source or (inside and source in target.parents):
            raise UsageError(f'{option} {out}: would write {"into" if target != source else "over"} {what} '
                             f'({given}), which this command reads; give another path')
        if option == '--report' and name in DATASET_OPTIONS:
            for folder in sorted(_scanned_folders(source)):
                if target == folder or folder in target.parents:
                    raise UsageError(f'{option} {out}: would put its plots among the images of {what} ({given}) in '
                                     f'{folder}, which this command reads by scanning folders (they would become '
                                     'frames); give another path')
    saved = _saved_folder(target)
    if saved:
        raise UsageError(f'{option} {out}: would write into {saved}; give another path')
    model = getattr(args, 'save_model', None)
    if model and (target == Path(model).resolve() or Path(model).resolve() in target.parents):
        raise UsageError(f'{option} {out}: would write into --save-model {model}; give another path')


def _results_file(path: Path) -> str | None:
    """Why an existing file is not a JSON file of results that --overwrite may replace (None: it is one)."""
    import json
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return 'not a JSON file'
    if not isinstance(doc, dict):
        return 'not a JSON object of results'
    if doc.get('format') == RESULTS_FORMAT:
        return None
    if doc.get('format') == 'place_recognition.model':
        return "a model's model.json"
    if 'simulator_version' in doc:
        return "a simulated run's run.json"
    if 'format' not in doc and (isinstance(doc.get('meta'), dict) or {'selection', 'model'} <= doc.keys()):
        return None      # results written before they carried their format: evaluate / experiment / replay, bench
    return 'no results of this package'


def _report_files(args: argparse.Namespace) -> tuple[str, ...]:
    """The files the command's --report writes: a bag replay's, or an evaluation's."""
    from place_recognition.evaluation.report_files import EVALUATION_FILES, LIVE_FILES
    return LIVE_FILES if getattr(args, 'command', None) == 'replay' else EVALUATION_FILES


def check_outputs(args: argparse.Namespace) -> None:
    """Fail before any work if an output path cannot be written or would replace something the user saved:
    an existing --json file is replaced (--overwrite) only when it holds results, and no output goes over or
    into an input of the command."""
    overwrite = getattr(args, 'overwrite', False)
    for option in ('json', 'report', 'save_model'):
        if getattr(args, option, None) == '':
            raise UsageError(f"--{option.replace('_', '-')} needs a path, got an empty one")
    if getattr(args, 'json', None):
        out = Path(args.json)
        if out.is_dir():
            raise UsageError(f'--json {out}: is a folder; give a file name, e.g. {out / "result.json"}')
        _not_an_input(args, out, '--json')
        if out.exists() and not overwrite:
            raise UsageError(f'{out} exists; choose another --json file or pass --overwrite')
        why = _results_file(out) if out.exists() else None
        if why:
            raise UsageError(f'--json {out}: exists and is {why}; --overwrite replaces only a JSON file of results')
        check_writable(out, '--json')
    if getattr(args, 'report', None):
        out = Path(args.report)
        _not_an_input(args, out, '--report')
        if out.exists() and not out.is_dir():
            raise UsageError(f'--report {out}: exists and is not a folder; give a folder for report.md and the plots')
        problem = report_folder_problem(out, _report_files(args), TITLES, overwrite)
        if problem:
            raise UsageError(f'--report {problem}')
        check_writable(out, '--report')
    if getattr(args, 'json', None) and getattr(args, 'report', None):
        js, report = Path(args.json).resolve(), Path(args.report).resolve()
        if js == report or (js.parent == report and (js.name == 'report.md' or js.suffix == '.png')):
            raise UsageError(f'--json {args.json} and --report {args.report}: the report would replace the JSON; '
                             'give them different paths')
    if getattr(args, 'save_model', None):
        check_out(args.save_model, overwrite, '--save-model')


RESULTS_FORMAT = 'place_recognition.results'


def write_json(path: str, result: dict) -> None:
    """Write `result` as strict JSON to `path`, marked as results (`format`: what `--overwrite` may replace),
    and say so."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(jsonio.dumps({'format': RESULTS_FORMAT, **result}, indent=1) + '\n')
    print(f'wrote {path}')


def write_outputs(args: argparse.Namespace, result: dict) -> None:
    """--json and --report of an evaluation result."""
    if args.json:
        write_json(args.json, result)
    if getattr(args, 'report', None):
        from place_recognition.evaluation.report import write_report
        path = write_report(result, args.report, overwrite=args.overwrite)
        print(f'wrote {path}')


def skipped_note(dataset, spec: str, recorded: str = "in model.json as skipped_while_reading") -> str | None:
    """The line that says which frames of the data set `spec` were skipped while reading (no label, an encoding
    the package does not decode, ...): frames a model is not trained on must not go missing in silence."""
    from place_recognition.data.folders import REACHED_TWICE
    skipped = {reason: n for reason, n in (getattr(dataset, 'skipped', {}) or {}).items() if reason != REACHED_TWICE}
    if not skipped:
        return None
    counts = ', '.join(f'{reason} {n}' for reason, n in skipped.items())
    return (f'note: {sum(skipped.values())} frame(s) of {spec} skipped while reading ({counts}); not trained on '
            f'(recorded {recorded})')


def frame_size_notes(facts: dict | None) -> list[str]:
    """The lines saying what was done to a run's frames of another size (`framesize.RunSize.facts`), once."""
    if not facts:
        return []
    from place_recognition.data.framesize import RunSize
    sizes = {tuple(int(v) for v in k.split('x')): int(n) for k, n in facts.get('frame_sizes', {}).items()}
    target = facts.get('frame_size')
    plan = RunSize(sizes, None if target is None else tuple(target), int(facts.get('resized_frames', 0)),
                   bool(facts.get('applied', True)))
    return [f'note: {line}' for line in plan.notes()]


def pct(x) -> str:
    """A fraction as a percentage with one decimal ('n/a' for None/NaN), so 99.5 % never reads 100 %."""
    return 'n/a' if x is None or x != x else f'{100 * x:.1f}%'


# --------------------------------------------------------------------------- argv and stdout
def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def join_negative_values(argv: list[str]) -> list[str]:
    """`--tau -inf` -> `--tau=-inf`: argparse reads a value that starts with '-' as an option unless it
    looks like -5 or -.5, so `-inf` and `-1e3` would need the `=` form."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if (a.startswith('--') and '=' not in a and i + 1 < len(argv) and argv[i + 1].startswith('-')
                and _is_number(argv[i + 1])):
            out.append(f'{a}={argv[i + 1]}')
            i += 2
        else:
            out.append(a)
            i += 1
    return out


def quiet_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass
