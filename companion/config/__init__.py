"""The project's configuration files, shipped inside the package.

gains.toml (the trajectory controllers), attitude_loop.toml (the companion's attitude
loop), trajectories/*.toml (example paths) and the Zenoh JSON5 examples. Code finds them
with `config_path(name)` (importlib.resources), so they are there after a plain
`pip install`, wherever the package was installed.
"""

from __future__ import annotations

import pathlib
from importlib import resources


def config_path(name: str) -> pathlib.Path:
    """The file `name` (e.g. "gains.toml", "trajectories/box.toml") of this package."""
    return pathlib.Path(str(resources.files(__name__).joinpath(name)))
