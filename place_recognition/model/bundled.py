"""Where the bundled model lives: `models/default` of a source checkout, or where setup.py installed it.

setup.py installs every file under `models/` to `share/place_recognition/models/` (colcon: the
package's share directory, found through the ament index; pip: below `sys.prefix`). The model is
made by `make model` (see README, "Bundled model").
"""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = 'place_recognition'
DEFAULT = 'default'


def model_candidates(name: str = DEFAULT) -> list[Path]:
    """Folders that may hold the bundled model `name`, in the order they are tried."""
    out = [Path(__file__).resolve().parents[2] / 'models' / name,
           Path(sys.prefix) / 'share' / PACKAGE / 'models' / name]
    try:      # the ament index (a colcon install); without a sourced ROS environment it is simply absent
        from ament_index_python.packages import get_package_share_directory
        out.append(Path(get_package_share_directory(PACKAGE)) / 'models' / name)
    except Exception:  # ImportError, PackageNotFoundError, or ValueError when AMENT_PREFIX_PATH is unset
        pass
    return out


def default_model_dir(name: str = DEFAULT) -> Path:
    """The first folder of `model_candidates` that holds a model.json; FileNotFoundError (one line) if none."""
    candidates = model_candidates(name)
    for folder in candidates:
        if (folder / 'model.json').is_file():
            return folder
    raise FileNotFoundError(f"no bundled model '{name}' (looked in {', '.join(str(c) for c in candidates)}); "
                            'run `make model` to build it')
