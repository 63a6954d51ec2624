"""PX4's mission transfer protocol and FTP refusals, message by message (no sockets)."""

import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.autopilot import ftp
from sitl_bridge.autopilot.counters import Counters
from sitl_bridge.autopilot.mission import RETRY_S, TIMEOUT_S, MissionService

MISSION, FENCE, RALLY = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)
GCS = (255, 190)


class _Sink:
    def __init__(self):
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)

    def take(self):
        out, self.sent = self.sent, []
        return out


def _from(msg, sender=GCS):
    msg.pack(mavlink.MAVLink(None, srcSystem=sender[0], srcComponent=sender[1]))
    return msg


def _service():
    texts = []
    return MissionService(1, Counters(), lambda sev, t: texts.append(t)), texts


def _waypoint(seq, lat=47.3977, mission_type=MISSION, frame=6):
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, frame, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
        round(lat * 1e7), round(8.5456 * 1e7), 10.0 + seq, mission_type,
    )  # fmt: skip


@pytest.mark.parametrize("mission_type", [MISSION, FENCE, RALLY])
def test_empty_store_answers_count_zero(mission_type):
    service, _ = _service()
    link = _Sink()
    service.handle(_from(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type)), link, 0)
    (count,) = link.sent
    assert count.get_type() == "MISSION_COUNT" and count.count == 0
    assert count.mission_type == mission_type and count.target_system == 255


def _upload(service, link, n, mission_type=MISSION, now=0.0):
    service.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, n, mission_type)), link, now)
    for seq in range(n):
        (req,) = link.take()
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == seq
        service.handle(_from(_waypoint(seq, mission_type=mission_type)), link, now)
    (ack,) = link.take()
    return ack


def test_upload_then_download_returns_the_items():
    service, _ = _service()
    link = _Sink()
    ack = _upload(service, link, 3)
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_ACCEPTED
    service.handle(_from(mavlink.MAVLink_mission_request_list_message(1, 1, MISSION)), link, 0)
    assert link.take()[0].count == 3
    for seq in range(3):
        service.handle(_from(mavlink.MAVLink_mission_request_int_message(1, 1, seq)), link, 0)
        (item,) = link.take()
        assert item.seq == seq and item.z == 10.0 + seq and item.x == round(47.3977e7)
    service.handle(_from(mavlink.MAVLink_mission_request_message(1, 1, 2)), link, 0)  # repeat
    (item,) = link.take()
    assert item.get_type() == "MISSION_ITEM" and abs(item.x - 47.3977) < 1e-6
    service.handle(_from(mavlink.MAVLink_mission_ack_message(1, 1, 0, MISSION)), link, 0)
    assert len(service.items(MISSION)) == 3 and service.items(FENCE) == ()


def test_clear_all_acks_and_empties_every_store():
    service, _ = _service()
    link = _Sink()
    _upload(service, link, 2, FENCE)
    msg = mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_ALL)
    service.handle(_from(msg), link, 0)
    (ack,) = link.take()
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and service.items(FENCE) == ()


def test_too_many_items_is_no_space():
    service, _ = _service()
    link = _Sink()
    service.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 65, FENCE)), link, 0)
    (ack,) = link.sent
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE


def test_a_second_uploader_is_refused_while_one_is_busy():
    service, texts = _service()
    link = _Sink()
    service.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2)), link, 0)
    link.take()
    other = _from(mavlink.MAVLink_mission_count_message(1, 1, 2), sender=(42, 1))
    service.handle(other, link, 0)
    (ack,) = link.sent
    assert ack.type == mavlink.MAV_MISSION_ERROR and ack.target_system == 42 and texts


def test_unsupported_frame_and_bad_latitude_abort_the_upload():
    service, _ = _service()
    link = _Sink()
    service.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2)), link, 0)
    link.take()
    service.handle(_from(_waypoint(0, frame=mavlink.MAV_FRAME_LOCAL_NED)), link, 0)
    assert link.take()[0].type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    service.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 1)), link, 0)
    link.take()
    service.handle(_from(_waypoint(0, lat=95.0)), link, 0)
    assert link.take()[0].type == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert service.items(MISSION) == ()


def test_upload_retries_then_times_out():
    service, texts = _service()
    link = _Sink()
    service.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2)), link, 0.0)
    link.take()
    service.pump(RETRY_S / 2)
    assert link.take() == []
    service.pump(RETRY_S * 1.5)
    (again,) = link.take()
    assert again.seq == 0
    service.pump(TIMEOUT_S + 0.1)
    assert "Operation timeout" in texts
    assert _upload(service, link, 1, now=10.0).type == mavlink.MAV_MISSION_ACCEPTED


def test_messages_for_another_vehicle_are_not_ours():
    service, _ = _service()
    assert not service.addressed(mavlink.MAVLink_mission_request_list_message(2, 1))
    assert service.addressed(mavlink.MAVLink_mission_request_list_message(1, 190))


def _ftp_request(opcode, size=0, seq=7):
    payload = struct.pack("<HBBBBBBI", seq, 0, opcode, size, 0, 0, 0, 0).ljust(251, b"\0")
    return _from(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, payload))


@pytest.mark.parametrize(
    ("opcode", "error"),
    [
        (ftp.OPEN_RO, ftp.ERR_FILE_NOT_FOUND),
        (ftp.LIST, ftp.ERR_FILE_NOT_FOUND),
        (ftp.READ, ftp.ERR_INVALID_SESSION),
        (ftp.CREATE, ftp.ERR_FILE_PROTECTED),
        (77, ftp.ERR_UNKNOWN_COMMAND),
        (ftp.NONE, None),
        (ftp.RESET, None),
    ],
)
def test_ftp_answers_every_opcode_at_once(opcode, error):
    req = _ftp_request(opcode)
    rep = ftp.reply(req, 255, 190)
    payload = bytes(rep.payload)
    seq, _, kind, _, req_opcode = struct.unpack_from("<HBBBB", payload)
    assert seq == 8 and req_opcode == opcode
    assert kind == (ftp.ACK if error is None else ftp.NAK)
    assert ftp.nak_error(rep) == error
    assert (rep.target_system, rep.target_component) == (255, 190)


def test_ftp_oversized_request_is_invalid_data_size():
    assert ftp.nak_error(ftp.reply(_ftp_request(ftp.OPEN_RO, size=250), 255, 190)) == 3
