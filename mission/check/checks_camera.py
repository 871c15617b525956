"""Camera frames: Kestrel's image transmission convention (docs/mavlink.md, "Camera frames").

A frame is CAMERA_IMAGE_CAPTURED (``file_url`` ``kestrel:frame?…`` with size and CRC-32),
DATA_TRANSMISSION_HANDSHAKE, then ENCAPSULATED_DATA × packets, nothing between them. A vehicle
that sends none of this (PX4 streams video by RTP instead) gets these checks skipped.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

from mavlink_contract.frames import (
    CHUNK_BYTES,
    FRAME_URL_PREFIX,
    FrameEncoding,
    FrameStream,
    FrameUrl,
    parse_frame_url,
)
from mavlink_contract.params import KS_CAM_RATE
from mission.check.registry import CheckContext, Group, check

FIRST_FRAME_WAIT_S = 2.5
"""How long to wait for a first CAMERA_IMAGE_CAPTURED before deciding there is no camera, s."""
FRAMES_PER_STREAM = 3
"""Frames of each stream looked at."""
COLLECT_WALL_S = 4.0
"""Most wall seconds spent gathering them."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_GREY = 0
"""PNG IHDR colour type of greyscale."""
JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"


@dataclass
class Frame:
    """One frame as received, and what is wrong with it."""

    capture: object
    url: FrameUrl | None
    handshake: object | None = None
    chunks: list = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def data(self) -> bytes:
        return b"".join(bytes(c.data) for c in self.chunks)


def _collect(ctx: CheckContext, per_stream: int = FRAMES_PER_STREAM) -> list[Frame]:
    """Frames following the packet sequence; skip when no Kestrel frame shows up."""
    link = ctx.link
    frames: list[Frame] = []
    current: Frame | None = None
    start = link.clock()
    captured = False
    for msg in link.messages(COLLECT_WALL_S + FIRST_FRAME_WAIT_S):
        if msg.get_srcSystem() != link.target_system:
            continue
        mtype = msg.get_type()
        if mtype == "CAMERA_IMAGE_CAPTURED":
            if current is not None:
                current.problems.append("next capture before the frame's last chunk")
                frames.append(current)
            url = msg.file_url if isinstance(msg.file_url, str) else msg.file_url.decode(errors="replace")
            if not url.startswith(FRAME_URL_PREFIX):
                ctx.skip(f"CAMERA_IMAGE_CAPTURED with a foreign file_url {url[:40]!r}: not Kestrel frames")
            current = Frame(msg, parse_frame_url(url))
            if current.url is None:
                current.problems.append(f"malformed URL {url!r}")
            captured = True
        elif current is None:
            pass
        elif mtype == "DATA_TRANSMISSION_HANDSHAKE" and current.handshake is None:
            current.handshake = msg
        elif mtype == "ENCAPSULATED_DATA" and current.handshake is not None:
            current.chunks.append(msg)
            if len(current.chunks) >= current.handshake.packets:
                frames.append(current)
                current = None
        else:
            current.problems.append(f"{mtype} inside the frame")
            frames.append(current)
            current = None
        if not captured and link.clock() - start > FIRST_FRAME_WAIT_S:
            break
        counts = {s: sum(1 for f in frames if f.url and f.url.stream is s) for s in FrameStream}
        if counts and min(counts.values()) >= per_stream:
            break
    if not frames:
        ctx.skip(f"no CAMERA_IMAGE_CAPTURED in {FIRST_FRAME_WAIT_S:g} s: the vehicle sends no "
                 "MAVLink camera frames")
    return frames


def _image_header_problem(u: FrameUrl, data: bytes) -> str | None:
    """Whether the encoded bytes are what the URL says: a 16-bit greyscale PNG of w×h, or a
    JPEG (SOI … EOI)."""
    if u.encoding is FrameEncoding.PNG16:
        if data[:8] != PNG_SIGNATURE or data[12:16] != b"IHDR":
            return "not a PNG"
        w, h, depth, colour = struct.unpack(">IIBB", data[16:26])
        if (w, h) != (u.width, u.height) or depth != 16 or colour != PNG_GREY:
            return f"PNG {w}x{h} {depth}-bit colour type {colour}, URL says {u.width}x{u.height} 16-bit grey"
        return None
    if data[:2] != JPEG_SOI or data[-2:] != JPEG_EOI:
        return "not a JPEG (SOI … EOI)"
    return None


def _verify(frame: Frame) -> None:
    """Fill ``frame.problems`` with everything that disagrees."""
    u, hs, cap = frame.url, frame.handshake, frame.capture
    if u is None:
        return
    p = frame.problems
    if cap.image_index != u.index:
        p.append(f"image_index {cap.image_index} ≠ URL index {u.index}")
    if cap.camera_id != u.stream.camera_id:
        p.append(f"camera_id {cap.camera_id} ≠ {u.stream.camera_id} for {u.stream.url_name}")
    if hs is None:
        p.append("no DATA_TRANSMISSION_HANDSHAKE")
        return
    want = (u.encoding.handshake_type, u.size_bytes, u.width, u.height, u.packets, CHUNK_BYTES)
    got = (hs.type, hs.size, hs.width, hs.height, hs.packets, hs.payload)
    if got != want:
        p.append(f"handshake (type,size,w,h,packets,payload) {got} ≠ URL's {want}")
    seqnrs = [c.seqnr for c in frame.chunks]
    if seqnrs != list(range(len(seqnrs))):
        p.append(f"seqnr {seqnrs[:6]}… not 0,1,2,… in order")
    data = frame.data
    if len(data) < u.size_bytes:
        p.append(f"{len(data)} bytes, URL size {u.size_bytes}")
        return
    body, pad = data[:u.size_bytes], data[u.size_bytes:]
    if zlib.crc32(body) & 0xFFFFFFFF != u.crc32:
        p.append(f"CRC-32 {zlib.crc32(body) & 0xFFFFFFFF:08x} ≠ URL crc {u.crc32:08x}")
    if pad.strip(b"\0"):
        p.append("last chunk not zero-padded")
    problem = _image_header_problem(u, body)
    if problem:
        p.append(problem)


@check(Group.CAMERA, "CAMERA_IMAGE_CAPTURED + DATA_TRANSMISSION_HANDSHAKE + ENCAPSULATED_DATA: "
       "index, sizes, seqnr, CRC-32 and image header agree", timeout_s=15, streaming=True)
def camera_frames_intact(ctx: CheckContext) -> None:
    """Kestrel frames follow the image transmission convention: the capture's URL, the
    handshake and the chunks agree (index, type, size, width, height, packet count, payload
    253), seqnr run 0…packets−1 with nothing between them, the CRC-32 of the bytes matches,
    and the bytes are the image the URL says (16-bit grey PNG of w×h, JPEG)."""
    frames = _collect(ctx)
    for f in frames:
        _verify(f)
    bad = [f for f in frames if f.problems]
    streams = sorted({f.url.stream.url_name for f in frames if f.url})
    sizes = {f.url.stream.url_name: f"{f.url.width}x{f.url.height} {f.url.size_bytes} B"
             for f in frames if f.url}
    ctx.saw(f"{len(frames)} frames ({', '.join(streams)}): " + "; ".join(f"{k} {v}" for k, v in sizes.items()))
    ctx.require(not bad, f"{len(bad)}/{len(frames)} frames wrong, e.g. "
                f"{bad[0].url.stream.url_name if bad and bad[0].url else '?'}: "
                f"{'; '.join(bad[0].problems) if bad else ''}")
    ctx.require(set(streams) == {s.url_name for s in FrameStream},
                f"only {streams}: expected depth and rgb")
    for s in FrameStream:
        idx = [f.url.index for f in frames if f.url and f.url.stream is s]
        ctx.require(idx == sorted(set(idx)), f"{s.url_name} indices not increasing: {idx}")


@check(Group.CAMERA, "captures stamped on the vehicle clock (≤ now), unit quaternion, depth and "
       "RGB of one capture equal, rate = KS_CAM_RATE ±20 %", timeout_s=15, streaming=True)
def camera_capture_clock(ctx: CheckContext) -> None:
    """CAMERA_IMAGE_CAPTURED carries the vehicle's clock (time_boot_ms no later than the
    telemetry's), a unit attitude quaternion, the same time for the depth and RGB frames of
    one capture, and frames come at KS_CAM_RATE on those timestamps (docs/mavlink.md)."""
    frames = _collect(ctx, per_stream=FRAMES_PER_STREAM + 1)
    now = ctx.link.vehicle_time_s
    ctx.require(now is not None, "no timestamped telemetry from the autopilot")
    for f in frames:
        t = f.capture.time_boot_ms / 1000.0
        ctx.require(t <= now + 1e-3, f"capture at {t:.3f} s after the vehicle clock {now:.3f} s")
        ctx.require(abs(math.sqrt(sum(q * q for q in f.capture.q)) - 1) < 1e-3,
                    f"quaternion {list(f.capture.q)} not unit")
    by_index: dict[tuple[int, int], set[int]] = {}
    for f in frames:
        if f.url:
            by_index.setdefault((f.url.stream, f.url.index), set()).add(f.capture.time_boot_ms)
    depth = sorted(f.capture.time_boot_ms for f in frames if f.url and f.url.stream is FrameStream.DEPTH)
    rgb = sorted(f.capture.time_boot_ms for f in frames if f.url and f.url.stream is FrameStream.RGB)
    common = set(depth) & set(rgb)
    ctx.require(bool(common), "no depth and RGB frame share a capture time")
    ctx.require(len(depth) >= 2, f"{len(depth)} depth frames")
    rate = (len(depth) - 1) / ((depth[-1] - depth[0]) / 1000.0) if depth[-1] > depth[0] else math.inf
    want = ctx.facts.param_value(KS_CAM_RATE) if ctx.facts.kestrel() else None
    ctx.saw(f"{rate:.1f} frames/s on capture stamps" + (f", {KS_CAM_RATE} {want:g}" if want else "")
            + f"; newest capture {(now - depth[-1] / 1000.0) * 1000:.0f} ms before the clock")
    if want:
        ctx.require(abs(rate - want) <= 0.2 * want, f"{rate:.1f} frames/s, {KS_CAM_RATE} {want:g}")
