"""Where the package's configuration files are, in a source checkout and in an install tree."""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE_NAME = 'dnc_mpc_ros'


def config_dir() -> Path:
    """Return the ``config/`` directory.

    Order: ``$DNC_MPC_CONFIG_DIR``; the source checkout (editable install, next to this
    package); the package's share directory in the ament index (a colcon install, as
    ``ros2 run`` uses it); ``<sys.prefix>/share/dnc_mpc_ros/config`` (a pip install).
    """
    env = os.environ.get('DNC_MPC_CONFIG_DIR')
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent.parent / 'config'
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            share = Path(get_package_share_directory(PACKAGE_NAME)) / 'config'
            if share.is_dir():
                return share
        except PackageNotFoundError:
            pass
    except ImportError:  # pragma: no cover - ament_index_python comes with the rclpy wheels
        pass
    prefix = Path(sys.prefix) / 'share' / PACKAGE_NAME / 'config'
    if prefix.is_dir():
        return prefix
    raise FileNotFoundError('cannot find the dnc_mpc_ros config/ directory (source checkout, '
                            'ament index, or sys.prefix/share); set DNC_MPC_CONFIG_DIR')


def config_file(name: str) -> Path:
    """Return ``config/<name>``, raising FileNotFoundError naming it when absent."""
    path = config_dir() / name
    if not path.is_file():
        raise FileNotFoundError(f'config file not found: {path}')
    return path
