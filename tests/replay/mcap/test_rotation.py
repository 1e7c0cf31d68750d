"""The gateway's recorder plugin: one MCAP file, or a directory rotated by size."""

from __future__ import annotations

import threading

import can


def test_rotating_recorder_starts_new_files(tmp_path):
    from gateway.service.core import SCHEMAS, TOPIC_STATUS
    from replay.mcap.rotation import RotatingRecorder

    r = RotatingRecorder(tmp_path, 1, {"source": "test"})
    r.rotate_bytes = 1  # any content forces a new file at the next status record
    name, schema = SCHEMAS[TOPIC_STATUS]
    msg = can.Message(arbitration_id=0x18FEF100, data=bytes(8), is_extended_id=True)
    for k in range(3):
        r.write_frame(msg)
        threading.Event().wait(0.4)  # the writer thread flushes every 0.25 s
        r.write_json(TOPIC_STATUS, name, schema, {"t": k, "engaged": False,
                                                  "state": "disengaged"}, k)
    r.close()
    assert len(r.files) >= 2 and all(f.is_file() for f in r.files)
