"""Camera frames over MAVLink: reassembly and verification (docs/mavlink.md, 'Camera frames').

One frame = CAMERA_IMAGE_CAPTURED, DATA_TRANSMISSION_HANDSHAKE, ENCAPSULATED_DATA × packets,
in that order with nothing between them. In real time it spans several UDP datagrams (the
bridge, like PX4, keeps datagrams within the MTU); a lockstep step reply carries it whole in one.
The assembler follows the packet sequence across datagrams; a lost datagram shows as a skipped
seqnr, a frame cut short by another message, or a CRC-32 mismatch (chunks of the next frame
filling a lost tail), and the frame is dropped. A frame is handed out only when every check passed:
URL index = image_index, handshake size/width/height/packets/payload/type match the URL,
every seqnr arrived exactly once and in order, CRC-32 of the encoded bytes matches, the frame
is newer than the last one of its stream (and not captured before the last sim reset), and the
image decodes to the announced shape. Anything else is dropped and counted by reason.

Images: depth → float32 metres, shape (h, w) (PNG16 units × ``scale``); RGB → uint8,
shape (h, w, 3), channel order R, G, B.
"""
from __future__ import annotations

import enum
import time
import zlib
from collections import Counter, deque
from dataclasses import dataclass

import cv2
import numpy as np

from mavlink_contract.frames import (CHUNK_BYTES, FrameStream, FrameUrl, frame_packets,
                                     parse_frame_url)

from .base import FrameDropReason

try:  # libjpeg-turbo without OpenCV's overhead: same pixels, half the time (160² q90: 58 vs 119 µs)
    from simplejpeg import decode_jpeg as _decode_jpeg
except ImportError:  # pragma: no cover - simplejpeg is a dependency
    _decode_jpeg = None


class Stream(enum.Enum):
    """A camera stream as the agent names it; the value is the frame URL's ``stream=`` name.
    Its wire identity is ``mavlink_contract.frames.FrameStream`` (``camera_id``)."""

    DEPTH = FrameStream.DEPTH.url_name
    RGB = FrameStream.RGB.url_name

    @property
    def wire(self) -> FrameStream:
        """The contract's stream (value = CAMERA_IMAGE_CAPTURED.camera_id)."""
        return FrameStream[self.name]

    @property
    def camera_id(self) -> int:
        return self.wire.camera_id


_OF_WIRE = {s.wire: s for s in Stream}


STALE_INDEX_WINDOW = 64
"""A whole frame whose index is 1…this many behind the newest of its stream is stale (a
reordering link delivered it late); further behind is a vehicle that restarted (indices begin
again at 0): taken."""
REBOOT_MS = 10_000
"""A capture this much (ms) or more before ``min_capture_ms`` is a restarted vehicle's: taken."""


@dataclass(frozen=True)
class CapturePose:
    """Vehicle pose at capture (CAMERA_IMAGE_CAPTURED): degrees, metres, q NED → body FRD."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    q_wxyz: tuple[float, float, float, float]


@dataclass(frozen=True)
class CameraFrame:
    """A whole, verified, decoded camera frame."""

    stream: Stream
    index: int  #: per-stream frame index (never reset over the bridge's lifetime)
    time_boot_ms: int  #: simulated capture time
    width: int
    height: int
    image: np.ndarray  #: depth float32 metres (h, w) or RGB uint8 (h, w, 3)
    encoded_size_bytes: int
    crc32: int
    pose: CapturePose
    source_system_id: int
    source_component_id: int
    received_wall_s: float  #: time.monotonic() when it was completed
    #: depth: the PNG's uint16 units as sent (image = raw × the URL's scale; mm by default);
    #: RGB: None
    raw: np.ndarray | None = None

    @property
    def capture_time_s(self) -> float:
        return self.time_boot_ms / 1000.0


class _State(enum.Enum):
    IDLE = 0  #: nothing pending; stray chunks are ignored (counted as orphan chunks)
    CAPTURED = 1  #: capture seen, waiting for the handshake
    RECEIVING = 2  #: handshake seen, chunks arriving
    STAGED = 3  #: all chunks arrived and checked; committed at the next non-chunk / datagram end
    DISCARD = 4  #: pending frame dropped; swallow its remaining chunks silently


class FrameAssembler:
    """State machine that turns the message sequence into verified frames.

    Feed it in wire order: ``on_capture(msg)``, ``on_handshake(msg)``,
    ``on_chunk(seqnr, data)``, ``on_other()`` for any other message, and ``end_of_datagram()``
    after each UDP datagram (stream transports never call it). A frame may span datagrams: it
    stays pending until its last chunk, and any other message (or the next capture) before that
    drops it as INCOMPLETE. Not thread-safe.
    """

    def __init__(self, history: int = 64) -> None:
        self.drops: Counter = Counter()
        self.ok: Counter = Counter()
        self.orphan_chunks = 0
        self._latest: dict[Stream, CameraFrame] = {}
        self._completed: deque[tuple[int, CameraFrame]] = deque(maxlen=history)
        self.completed_count = 0  #: number of frames handed out so far (a sequence counter)
        self._last_index: dict[Stream, int] = {}
        self.min_capture_ms: int | None = None
        """Frames captured before this vehicle time (ms) are stale: the link sets it at a sim
        reset's ACK to the newest vehicle time it had seen (the reset came after it)."""
        self._reset_pending()

    # -- public queries
    def latest(self, stream: Stream) -> CameraFrame | None:
        """The newest whole frame of ``stream``, or None."""
        return self._latest.get(stream)

    def completed_since(self, count: int) -> list[CameraFrame]:
        """Frames completed after the ``completed_count`` value ``count`` (oldest first)."""
        return [f for n, f in self._completed if n > count]

    # -- feeding
    def on_capture(self, m, sysid: int = 0, compid: int = 0) -> None:
        """CAMERA_IMAGE_CAPTURED."""
        self._commit_or_abort()
        url = m.file_url if isinstance(m.file_url, str) else m.file_url.decode("ascii", "replace")
        if not url.startswith("kestrel:"):
            return  # a foreign camera's capture: not a Kestrel frame, not ours to judge
        u = parse_frame_url(url)
        if u is None:
            return self._drop_new(FrameDropReason.BAD_URL)
        if u.index != m.image_index:
            return self._drop_new(FrameDropReason.INDEX_MISMATCH)
        if m.camera_id != u.stream.camera_id:
            return self._drop_new(FrameDropReason.STREAM_MISMATCH)
        if m.capture_result != 1:
            return self._drop_new(FrameDropReason.CAPTURE_FAILED)
        self._url = u
        self._stream = _OF_WIRE[u.stream]
        self._cap = m
        self._src = (sysid, compid)
        self._state = _State.CAPTURED

    def on_handshake(self, m) -> None:
        """DATA_TRANSMISSION_HANDSHAKE."""
        st = self._state
        if st is _State.STAGED:
            self._commit_or_abort()
            st = self._state
        if st is _State.DISCARD:
            return  # part of a frame already dropped and counted
        if st is _State.IDLE:
            self._state = _State.DISCARD
            self.drops[FrameDropReason.HANDSHAKE_WITHOUT_CAPTURE] += 1
            return
        if st is _State.RECEIVING:
            return self._drop_pending(FrameDropReason.DUPLICATE_HANDSHAKE)
        u = self._url
        packets = frame_packets(u.size_bytes)
        if (m.size != u.size_bytes or m.width != u.width or m.height != u.height
                or m.packets != packets or m.payload != CHUNK_BYTES
                or m.type != u.encoding.handshake_type):
            return self._drop_pending(FrameDropReason.HANDSHAKE_MISMATCH)
        self._packets = packets
        self._chunks = []
        self._state = _State.RECEIVING

    def on_chunk(self, seqnr: int, data) -> None:
        """ENCAPSULATED_DATA: ``data`` is the (possibly zero-truncated) 253-byte payload."""
        st = self._state
        if st is _State.RECEIVING:
            n = len(self._chunks)
            if seqnr == n:
                self._chunks.append(bytes(data))
                if n + 1 == self._packets:
                    self._finish()
                return
            reason = FrameDropReason.MISSING_CHUNK if seqnr > n else FrameDropReason.DUPLICATE_CHUNK
            return self._drop_pending(reason)
        if st is _State.STAGED:
            reason = (FrameDropReason.DUPLICATE_CHUNK if seqnr < self._packets
                      else FrameDropReason.EXTRA_CHUNK)
            return self._drop_pending(reason)
        if st is _State.CAPTURED:
            return self._drop_pending(FrameDropReason.MISSING_HANDSHAKE)
        self.orphan_chunks += 1

    def on_other(self) -> None:
        """Any message that is not a frame message: a pending frame must be whole by now."""
        if self._state is not _State.IDLE:
            self._commit_or_abort()

    def end_of_datagram(self) -> None:
        """A UDP datagram ended: a frame whose last chunk arrived is handed out now; one still
        waiting for chunks stays pending (frames span datagrams in real time)."""
        if self._state is _State.STAGED:
            self._commit_or_abort()

    # -- internals
    def _reset_pending(self) -> None:
        self._state = _State.IDLE
        self._url: FrameUrl | None = None
        self._stream: Stream | None = None
        self._cap = None
        self._chunks = []
        self._packets = 0
        self._staged: CameraFrame | None = None
        self._src = (0, 0)

    def _drop_new(self, reason: FrameDropReason) -> None:
        self.drops[reason] += 1
        self._reset_pending()
        self._state = _State.DISCARD

    def _drop_pending(self, reason: FrameDropReason) -> None:
        self.drops[reason] += 1
        self._reset_pending()
        self._state = _State.DISCARD

    def _commit_or_abort(self) -> None:
        st = self._state
        if st is _State.STAGED:
            f = self._staged
            self._reset_pending()
            self._publish(f)
        elif st is _State.CAPTURED:
            self._reset_pending()
            self.drops[FrameDropReason.MISSING_HANDSHAKE] += 1
        elif st is _State.RECEIVING:
            self._reset_pending()
            self.drops[FrameDropReason.INCOMPLETE] += 1
        else:
            self._reset_pending()

    def _finish(self) -> None:
        u = self._url
        chunks = self._chunks
        for i, c in enumerate(chunks):
            if len(c) < CHUNK_BYTES:
                chunks[i] = c + bytes(CHUNK_BYTES - len(c))
        blob = b"".join(chunks)
        if any(blob[u.size_bytes:]):  # the padding of the last chunk must be zeros
            return self._drop_pending(FrameDropReason.EXTRA_CHUNK)
        blob = blob[:u.size_bytes]
        if zlib.crc32(blob) != u.crc32:
            return self._drop_pending(FrameDropReason.CRC_MISMATCH)
        c = self._cap
        stream = self._stream
        last = self._last_index.get(stream)
        if last == u.index:
            return self._drop_pending(FrameDropReason.DUPLICATE_FRAME)
        if last is not None and 0 < last - u.index <= STALE_INDEX_WINDOW:
            return self._drop_pending(FrameDropReason.STALE_FRAME)
        floor = self.min_capture_ms
        if floor is not None and 0 < floor - c.time_boot_ms < REBOOT_MS:
            return self._drop_pending(FrameDropReason.STALE_FRAME)
        decoded = decode_image(stream, blob, u.width, u.height, u.metres_per_unit)
        if isinstance(decoded, FrameDropReason):
            return self._drop_pending(decoded)
        img, raw = decoded
        pose = CapturePose(c.lat * 1e-7, c.lon * 1e-7, c.alt / 1000.0, c.relative_alt / 1000.0,
                           tuple(float(x) for x in c.q))
        self._staged = CameraFrame(stream, u.index, c.time_boot_ms, u.width, u.height, img,
                                   u.size_bytes, u.crc32, pose, self._src[0], self._src[1],
                                   time.monotonic(), raw)
        self._state = _State.STAGED

    def _publish(self, f: CameraFrame) -> None:
        self._last_index[f.stream] = f.index
        self._latest[f.stream] = f
        self.ok[f.stream] += 1
        self.completed_count += 1
        self._completed.append((self.completed_count, f))


def decode_image(stream: Stream, blob: bytes, w: int, h: int, scale: float):
    """Decode an encoded frame → (image, raw) or a FrameDropReason.

    Depth: image float32 metres = raw uint16 units × ``scale``; RGB: image uint8 RGB, raw None.
    """
    buf = np.frombuffer(blob, np.uint8)
    try:
        if stream is Stream.DEPTH:
            raw = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
            if raw is None:
                return FrameDropReason.DECODE_ERROR
            if raw.dtype != np.uint16 or raw.shape != (h, w):
                return FrameDropReason.SHAPE_MISMATCH
            img = raw.astype(np.float32)
            img *= np.float32(scale)
            return img, raw
        if _decode_jpeg is not None:
            try:
                rgb = _decode_jpeg(blob, colorspace="RGB")
            except ValueError:
                return FrameDropReason.DECODE_ERROR
        else:  # pragma: no cover - simplejpeg is a dependency
            bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            if bgr is None:
                return FrameDropReason.DECODE_ERROR
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if rgb.shape != (h, w, 3):
            return FrameDropReason.SHAPE_MISMATCH
        return rgb, None
    except cv2.error:
        return FrameDropReason.DECODE_ERROR
