"""Where a finished run's files are read from: the folder of the config.yml it was loaded from, not the paths stored
when it was trained, so that a copied or moved run evaluates, views and exports as itself."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Optional, Sequence

LOGGER = logging.getLogger("nerfvo.run_location")


def as_run_in(config, run_dir: Path):
    """A loaded config.yml made to read (and write) every file of its run in `run_dir`."""
    config.output_dir, config.experiment_name, config.method_name, config.timestamp = run_dir, "", "", ""
    config.pipeline.datamanager.dataparser.run_dir = run_dir
    return config


def config_on_command_line(argv: Optional[Sequence[str]] = None) -> Optional[Path]:
    """The config.yml given as `--load-config` (ns-viewer, ns-export, ns-render, ns-eval), if any."""
    argv = list(sys.argv[1:] if argv is None else argv)
    for i, arg in enumerate(argv):
        if arg.startswith("--load-config="):
            return Path(arg.split("=", 1)[1])
        if arg in ("--load-config", "--load_config") and i + 1 < len(argv):
            return Path(argv[i + 1])
    return None


def loaded_from_elsewhere(config, stored: Path, argv: Optional[Sequence[str]] = None) -> Optional[Path]:
    """The folder of the command line's config.yml when `config` was read from it and it does not lie in the stored
    folder `stored` (a copied or moved run); None otherwise. `ns-train --load-config` gives its run a new timestamp,
    so a training run is never taken for the loaded one."""
    given = config_on_command_line(argv)
    if given is None or not given.is_file():
        return None
    folder = given.resolve().parent
    if folder == Path(stored).resolve():
        return None
    import yaml

    try:
        loaded = yaml.load(given.read_text(), Loader=yaml.Loader)
    except Exception:  # noqa: BLE001 - not a config this run came from; nerfstudio reports its own error
        return None
    same = all(getattr(loaded, name, None) == getattr(config, name, None)
               for name in ("experiment_name", "method_name", "timestamp"))
    return folder if same else None


def follow_moved_run(config, stored: Path) -> bool:
    """Re-roots `config` in the folder it was loaded from when that is not its stored folder; says so once."""
    folder = loaded_from_elsewhere(config, stored)
    if folder is None:
        return False
    LOGGER.warning("nerfvo: reading the run from %s, where its config.yml lies (it was written in %s)", folder, stored)
    as_run_in(config, folder)
    return True
