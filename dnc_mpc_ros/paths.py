"""Where the package's configuration files are, in a source checkout and in an install tree."""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE_NAME = 'dnc_mpc_ros'


def config_dir() -> Path:
    """Return the ``config/`` directory.

    Order: ``$DNC_MPC_CONFIG_DIR``; the source checkout (editable install, next to this
    package); ``<prefix>/share/dnc_mpc_ros/config`` (pip or colcon install); the ament index.
    """
    env = os.environ.get('DNC_MPC_CONFIG_DIR')
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent.parent / 'config'
    if here.is_dir():
        return here
    prefix = Path(sys.prefix) / 'share' / PACKAGE_NAME / 'config'
    if prefix.is_dir():
        return prefix
    try:  # pragma: no cover - only on a colcon install without the above
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE_NAME)) / 'config'
    except Exception as exc:  # noqa: BLE001
        raise FileNotFoundError(
            'cannot find the dnc_mpc_ros config/ directory; set DNC_MPC_CONFIG_DIR') from exc


def config_file(name: str) -> Path:
    """Return ``config/<name>``, raising FileNotFoundError naming it when absent."""
    path = config_dir() / name
    if not path.is_file():
        raise FileNotFoundError(f'config file not found: {path}')
    return path
