"""The project's Fast DDS profile: find it and make this process (and its children) use it.

Every entry point calls :func:`use_dds_profile` before ``rclpy.init``. It points
``FASTRTPS_DEFAULT_PROFILES_FILE`` (read by Fast DDS 2.x, Jazzy's) and
``FASTDDS_DEFAULT_PROFILES_FILE`` (Fast DDS 3.x) at ``config/fastdds.xml``, unless the user set
either variable already: a user's own profile always wins. ``UMD_DDS_PROFILE`` selects:

* unset or ``default``: ``config/fastdds.xml`` (faster discovery; built-in transports, the
  topics over UDPv4);
* ``udp``: ``config/fastdds_udp.xml`` (the same, with UDPv4 only: no shared memory);
* ``none``: no profile (Fast DDS's own defaults).

The profile is found in the source tree (``<repo>/config``) or in an installed package's share
directory (``<prefix>/share/umd_rpm/config``, as setup.py's data_files install it).
No rclpy here.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import MutableMapping

from msg_defs.errors import ParameterError

__all__ = ['PROFILE_ENV', 'PROFILES', 'profile_path', 'use_dds_profile']

#: The environment variables Fast DDS reads its XML profile file from (2.x, 3.x).
PROFILE_ENV = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
#: ``UMD_DDS_PROFILE`` value -> file name under ``config/``.
PROFILES = {'default': 'fastdds.xml', 'udp': 'fastdds_udp.xml'}
_PACKAGE = 'umd_rpm'
#: ``config/`` of the source tree this module sits in.
SOURCE_CONFIG = Path(__file__).resolve().parents[1] / 'config'


def _candidates(name: str) -> list[Path]:
    out = [SOURCE_CONFIG / name]
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix, *os.environ.get(
            'AMENT_PREFIX_PATH', '').split(os.pathsep))):
        if prefix:
            out.append(Path(prefix) / 'share' / _PACKAGE / 'config' / name)
    return out


def profile_path(kind: str = 'default') -> Path:
    """The profile file of ``kind`` (a key of :data:`PROFILES`).

    Raises
    ------
    ParameterError
        ``kind`` is unknown, or the file is in neither the source tree nor a share directory.
    """
    if kind not in PROFILES:
        msg = f'UMD_DDS_PROFILE = {kind!r} is not one of {[*PROFILES, "none"]}'
        raise ParameterError(msg)
    tried = _candidates(PROFILES[kind])
    for p in tried:
        if p.is_file():
            return p
    msg = f'Fast DDS profile {PROFILES[kind]!r} not found; looked in {[str(p) for p in tried]}'
    raise ParameterError(msg)


def use_dds_profile(environ: MutableMapping[str, str] | None = None) -> Path | None:
    """Point Fast DDS at the project's profile unless the user chose one; call before
    ``rclpy.init``. Returns the profile now in use by this call, or None when the user's own
    profile (or ``UMD_DDS_PROFILE=none``) stays in force."""
    env = os.environ if environ is None else environ
    if any(env.get(k) for k in PROFILE_ENV):
        return None
    kind = env.get('UMD_DDS_PROFILE', 'default') or 'default'
    if kind == 'none':
        return None
    path = profile_path(kind)
    for k in PROFILE_ENV:
        env[k] = str(path)
    return path
