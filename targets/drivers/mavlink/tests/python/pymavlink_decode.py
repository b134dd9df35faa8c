"""pymavlink (PyPI) decodes a captured MAVLink flight: every datagram, each way.

Usage: pymavlink_decode.py CAPTURE KEY_FILE OUT

CAPTURE is JSON lines {"dir": "link" | "vehicle", "mono_ns": int, "hex": str}: the
datagrams the link sent to the vehicle and the vehicle's replies, in order. Each direction
is decoded by its own pymavlink parser (MAVLink 2, the ardupilotmega dialect, which
includes common) holding the signing key from KEY_FILE (64 hex digits): a frame decodes only
when its id is known, its CRC (with pymavlink's CRC extra for the id) matches, its length
is the message's and its signature verifies with the key and a timestamp newer than the
stream's last. Every frame pymavlink decoded goes to OUT as JSON lines {"dir", "msgid",
"name", "seq", "sysid", "compid", "signed", "link_id", "fields"} for the Rust test to
compare with what the link encoded. A negative control decodes the link's datagrams again
with a wrong key: pymavlink must refuse every one.

Prints `RESULT key=value` lines: per direction the datagrams, bytes, frames decoded, bytes
in no decoded frame and bad-data reports, then the wrong key's count of accepted frames.
"""

import json
import math
import sys

from pymavlink.dialects.v20 import ardupilotmega as mavlink2


def parser(key):
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = False
        mav.signing.allow_unsigned_callback = None
    return mav


def decode(mav, datagram):
    """Decoded frames and bad-data reports of one datagram (whole frames only)."""
    good, bad = [], []
    for m in mav.parse_buffer(bytearray(datagram)) or []:
        (bad if m.get_type() == "BAD_DATA" else good).append(m)
    # A datagram holds whole frames: nothing may be left half-parsed.
    leftover = mav.buf_len()
    if leftover:
        bad.append("%d bytes left in the parser" % leftover)
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    return good, bad


def field(v):
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # "nan", "inf", "-inf": JSON has no such numbers
    if isinstance(v, list):
        return [field(x) for x in v]
    return v


def main():
    capture, key_file, out_path = sys.argv[1:4]
    key = bytes.fromhex(open(key_file).read().strip())
    assert len(key) == 32, "a 32-byte key"
    records = [json.loads(l) for l in open(capture) if l.strip()]
    mavs = {"link": parser(key), "vehicle": parser(key)}
    stats = {d: {"datagrams": 0, "bytes": 0, "frames": 0, "frame_bytes": 0, "bad": 0} for d in mavs}
    with open(out_path, "w") as out:
        for r in records:
            d = r["dir"]
            data = bytes.fromhex(r["hex"])
            s = stats[d]
            s["datagrams"] += 1
            s["bytes"] += len(data)
            good, bad = decode(mavs[d], data)
            for b in bad:
                s["bad"] += 1
                if s["bad"] <= 5:
                    print("bad data (%s): %s" % (d, getattr(b, "reason", b)), flush=True)
            for m in good:
                s["frames"] += 1
                s["frame_bytes"] += len(m.get_msgbuf())
                fields = {k: field(v) for k, v in m.to_dict().items() if k != "mavpackettype"}
                out.write(
                    json.dumps(
                        {
                            "dir": d,
                            "msgid": m.get_msgId(),
                            "name": m.get_type(),
                            "seq": m.get_seq(),
                            "sysid": m.get_srcSystem(),
                            "compid": m.get_srcComponent(),
                            "signed": bool(m.get_signed()),
                            "link_id": m.get_link_id(),
                            "crc": m.get_crc(),
                            "fields": fields,
                        }
                    )
                    + "\n"
                )
    for d, s in stats.items():
        print(
            "RESULT dir=%s datagrams=%d bytes=%d frames=%d unframed_bytes=%d bad=%d signatures_good=%d"
            % (d, s["datagrams"], s["bytes"], s["frames"], s["bytes"] - s["frame_bytes"], s["bad"], mavs[d].signing.goodsig_count),
            flush=True,
        )
    # Negative control: the link's frames with a wrong key.
    wrong = parser(bytes(b ^ 0xFF for b in key))
    accepted = 0
    for r in records:
        if r["dir"] == "link":
            good, _ = decode(wrong, bytes.fromhex(r["hex"]))
            accepted += len(good)
    print("RESULT wrong_key_accepted=%d badsig=%d" % (accepted, wrong.signing.badsig_count), flush=True)


if __name__ == "__main__":
    main()
