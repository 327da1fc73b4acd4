"""The Fast DDS profile and its selection (:mod:`msg_defs.dds`), pure."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from msg_defs import dds
from msg_defs.errors import ParameterError

NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def _seconds(el: ET.Element) -> float:
    return (float(el.findtext('f:sec', '0', NS)) + 1e-9 * float(el.findtext('f:nanosec', '0', NS)))


@pytest.mark.unit
def test_selection_respects_the_user() -> None:
    env: dict[str, str] = {}
    path = dds.use_dds_profile(env)
    assert path is not None and path.name == 'fastdds.xml' and path.is_file()
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == env['FASTDDS_DEFAULT_PROFILES_FILE'] \
        == str(path)
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': '/mine.xml'}
    assert dds.use_dds_profile(env) is None
    assert env == {'FASTRTPS_DEFAULT_PROFILES_FILE': '/mine.xml'}     # untouched
    env = {'FASTDDS_DEFAULT_PROFILES_FILE': '/mine.xml'}
    assert dds.use_dds_profile(env) is None and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env
    env = {'UMD_DDS_PROFILE': 'none'}
    assert dds.use_dds_profile(env) is None and len(env) == 1
    env = {'UMD_DDS_PROFILE': 'udp'}
    assert dds.use_dds_profile(env) == dds.profile_path('udp')
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'].endswith('fastdds_udp.xml')
    with pytest.raises(ParameterError, match='UMD_DDS_PROFILE'):
        dds.use_dds_profile({'UMD_DDS_PROFILE': 'tcp'})


@pytest.mark.unit
def test_found_in_an_installed_share_directory(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    share = tmp_path / 'share' / 'umd_rpm' / 'config'
    share.mkdir(parents=True)
    (share / 'fastdds.xml').write_text((dds.SOURCE_CONFIG / 'fastdds.xml').read_text())
    monkeypatch.setattr(dds, 'SOURCE_CONFIG', tmp_path / 'no-source-tree')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    assert dds.profile_path() == share / 'fastdds.xml'
    with pytest.raises(ParameterError, match='fastdds_udp.xml'):
        dds.profile_path('udp')


@pytest.mark.unit
@pytest.mark.parametrize('kind', ['default', 'udp'])
def test_profile_values(kind: str) -> None:
    root = ET.parse(dds.profile_path(kind)).getroot()
    part = root.find('f:profiles/f:participant', NS)
    assert part is not None and part.get('is_default_profile') == 'true'
    disc = part.find('f:rtps/f:builtin/f:discovery_config', NS)
    assert disc is not None
    announce = _seconds(disc.find('f:leaseAnnouncement', NS))   # type: ignore[arg-type]
    lease = _seconds(disc.find('f:leaseDuration', NS))          # type: ignore[arg-type]
    assert announce == pytest.approx(0.5)
    assert lease == pytest.approx(5.0) and lease > 2.0 + 2 * announce   # rides a 2 s cut
    init = disc.find('f:initialAnnouncements', NS)
    assert init is not None and int(init.findtext('f:count', '', NS)) == 10
    builtin = part.findtext('f:rtps/f:useBuiltinTransports', None, NS)
    if kind == 'udp':
        assert builtin == 'false'
        tid = part.findtext('f:rtps/f:userTransports/f:transport_id', '', NS)
        types = {d.findtext('f:transport_id', '', NS): d.findtext('f:type', '', NS)
                 for d in root.iterfind('f:profiles/f:transport_descriptors/'
                                        'f:transport_descriptor', NS)}
        assert types == {tid: 'UDPv4'}
    else:
        assert builtin is None
        # the topics over UDP on every interface: not shared memory (a restarted node waited
        # for its data, docs/deployment.md section 3), and not 127.0.0.1 (two hosts need it)
        locs = part.findall('f:rtps/f:defaultUnicastLocatorList/f:locator', NS)
        assert [loc.findtext('f:udpv4/f:address', '', NS) for loc in locs] == ['0.0.0.0']
