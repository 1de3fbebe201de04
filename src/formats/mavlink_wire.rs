//! MAVLink frames from raw bytes (a UDP datagram, a TCP stream's buffer, a `.tlog` record),
//! through the `mavlink` crate's raw frame types and its `common` dialect, with every byte that
//! is not a usable frame accounted for by reason.
//!
//! The crate's connections skip a frame with a bad CRC without a word, and filter MAVLink 1 out
//! unless told otherwise; so the bytes are read here and each candidate frame is checked with
//! the crate's own [`MAVLinkV1MessageRaw`]/[`MAVLinkV2MessageRaw`] (length, CRC with the
//! message's CRC extra) before its payload is parsed by [`MavMessage::parse`].
//!
//! A `.tlog` (QGroundControl, MAVProxy, pymavlink) is a sequence of records, each an 8-byte
//! big-endian microsecond Unix timestamp followed by one frame.

use mavlink::dialects::common::MavMessage;
use mavlink::{
    MAV_STX, MAV_STX_V2, MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion,
    Message,
};

/// One frame, checked and parsed.
#[derive(Debug, Clone)]
pub struct Frame {
    pub version: MavlinkVersion,
    pub system_id: u32,
    pub component_id: u8,
    pub sequence: u8,
    pub msg: MavMessage,
}

/// Why bytes were not a usable frame: the counter each goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Refusal {
    /// Bytes before or between frames that start no frame (counted once per run of them).
    Garbage,
    /// A frame start whose header or body goes past the end of the bytes.
    Truncated,
    /// A complete frame whose checksum does not match.
    BadCrc,
    /// A frame of a message id the `common` dialect does not define (its CRC cannot be checked).
    UnknownMessage,
    /// A frame with a good checksum whose payload does not parse (e.g. an invalid enum value).
    MalformedPayload,
    /// MAVLink 2 incompatibility flags this parser does not support.
    UnsupportedFlags,
}

impl Refusal {
    /// The drop reason, as counted and shown in `touchdown watch`.
    pub fn reason(self) -> &'static str {
        match self {
            Refusal::Garbage => "garbage",
            Refusal::Truncated => "truncated_frame",
            Refusal::BadCrc => "bad_crc",
            Refusal::UnknownMessage => "unknown_message",
            Refusal::MalformedPayload => "malformed_payload",
            Refusal::UnsupportedFlags => "unsupported_flags",
        }
    }
}

/// What one candidate frame turned out to be, and how many bytes it used.
enum Candidate {
    Frame(Box<Frame>, usize),
    /// Not a frame; skip `skip` bytes (the frame's length if known, else 1 to resync).
    Refused(Refusal, usize),
    /// The bytes end inside this frame.
    Incomplete,
}

const V1_HEADER: usize = 6; // STX, len, seq, sys, comp, msgid
const V2_MIN_HEADER: usize = 10; // STX, len, incompat, compat, seq, sys, comp, msgid[3]

fn parse_one(bytes: &[u8]) -> Candidate {
    match bytes[0] {
        MAV_STX => {
            if bytes.len() < V1_HEADER {
                return Candidate::Incomplete;
            }
            let mut raw = MAVLinkV1MessageRaw::new();
            let len = V1_HEADER + bytes[1] as usize + 2;
            if bytes.len() < len {
                return Candidate::Incomplete;
            }
            raw.as_mut_slice()[..len].copy_from_slice(&bytes[..len]);
            let id = u32::from(raw.message_id());
            check(
                MavlinkVersion::V1,
                id,
                raw.has_valid_crc_with_extra_crc(MavMessage::extra_crc(id)),
                raw.payload(),
                (
                    u32::from(raw.system_id()),
                    raw.component_id(),
                    raw.sequence(),
                ),
                len,
            )
        }
        MAV_STX_V2 => {
            if bytes.len() < V2_MIN_HEADER {
                return Candidate::Incomplete;
            }
            if bytes[2] & !mavlink::consts::v2::SUPPORTED_IFLAGS != 0 {
                return Candidate::Refused(Refusal::UnsupportedFlags, 1);
            }
            let mut raw = MAVLinkV2MessageRaw::new();
            let n = bytes.len().min(mavlink::consts::MAX_FRAME_SIZE);
            raw.as_mut_slice()[..n].copy_from_slice(&bytes[..n]);
            // The length the header claims (signature and 32-bit system id included).
            let len = raw.raw_bytes().len();
            if bytes.len() < len {
                return Candidate::Incomplete;
            }
            let id = raw.message_id();
            check(
                MavlinkVersion::V2,
                id,
                raw.has_valid_crc_with_extra_crc(MavMessage::extra_crc(id)),
                raw.payload(),
                (raw.system_id(), raw.component_id(), raw.sequence()),
                len,
            )
        }
        _ => Candidate::Refused(Refusal::Garbage, 1),
    }
}

fn check(
    version: MavlinkVersion,
    id: u32,
    crc_ok: bool,
    payload: &[u8],
    (system_id, component_id, sequence): (u32, u8, u8),
    len: usize,
) -> Candidate {
    if MavMessage::default_message_from_id(id).is_none() {
        // Without the message's CRC extra its checksum cannot be checked: skip the frame as a
        // whole (a router's stream carries many messages of other dialects).
        return Candidate::Refused(Refusal::UnknownMessage, len);
    }
    if !crc_ok {
        // The length byte itself may be what is corrupt: resync from the next byte.
        return Candidate::Refused(Refusal::BadCrc, 1);
    }
    match MavMessage::parse(version, id, payload) {
        Ok(msg) => Candidate::Frame(
            Box::new(Frame {
                version,
                system_id,
                component_id,
                sequence,
                msg,
            }),
            len,
        ),
        Err(_) => Candidate::Refused(Refusal::MalformedPayload, len),
    }
}

/// Every frame in `bytes` and every refusal, in order. A datagram is complete: a frame start
/// whose frame would run past its end is one `Truncated` refusal, and scanning goes on after it
/// (a stray 0xFD/0xFE byte must not hide the frames behind it).
pub fn parse_datagram(bytes: &[u8]) -> Vec<Result<Frame, Refusal>> {
    let mut out = Vec::new();
    let mut in_garbage = false;
    scan(bytes, &mut out, &mut in_garbage, true);
    out
}

/// Scans `bytes` for frames. `in_garbage`: resyncing inside refused bytes, where an apparent
/// frame that fails is part of them (a corrupt frame is one refusal, however many 0xFD/0xFE it
/// holds); kept across calls by a stream. `complete`: no more bytes will follow (a datagram).
/// Returns how many bytes were used; with `complete = false` the rest starts an incomplete
/// frame, kept for the next read.
fn scan(
    bytes: &[u8],
    out: &mut Vec<Result<Frame, Refusal>>,
    in_garbage: &mut bool,
    complete: bool,
) -> usize {
    let mut at = 0;
    while at < bytes.len() {
        match parse_one(&bytes[at..]) {
            Candidate::Frame(f, len) => {
                out.push(Ok(*f));
                at += len;
                *in_garbage = false;
            }
            Candidate::Incomplete if !complete => return at,
            Candidate::Incomplete | Candidate::Refused(..) if *in_garbage => at += 1,
            Candidate::Incomplete => {
                out.push(Err(Refusal::Truncated));
                *in_garbage = true;
                at += 1;
            }
            // An unknown id's length is believed only if the next frame (or the end) follows it;
            // otherwise the start byte was a stray one.
            Candidate::Refused(Refusal::UnknownMessage, len)
                if at + len == bytes.len()
                    || matches!(bytes.get(at + len), Some(&MAV_STX | &MAV_STX_V2)) =>
            {
                out.push(Err(Refusal::UnknownMessage));
                at += len;
            }
            Candidate::Refused(Refusal::UnknownMessage, _)
            | Candidate::Refused(Refusal::Garbage, _) => {
                out.push(Err(Refusal::Garbage));
                *in_garbage = true;
                at += 1;
            }
            Candidate::Refused(r, skip) => {
                out.push(Err(r));
                at += skip;
                *in_garbage = skip == 1;
            }
        }
    }
    at
}

/// Frames from a byte stream (TCP) that arrives in arbitrary pieces.
#[derive(Debug, Default)]
pub struct StreamParser {
    buf: Vec<u8>,
    in_garbage: bool,
}

impl StreamParser {
    /// Appends `bytes` and returns the frames (and refusals) now complete; the start of an
    /// incomplete frame is kept for the next call.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Result<Frame, Refusal>> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        let used = scan(&self.buf, &mut out, &mut self.in_garbage, false);
        self.buf.drain(..used);
        out
    }

    /// Bytes held for an incomplete frame (at the end of the stream, one `Truncated`).
    pub fn pending(&self) -> usize {
        self.buf.len()
    }
}

/// Encodes one message as a MAVLink 1 or 2 frame (for `touchdown mavsim` and tests).
pub fn encode(version: MavlinkVersion, header: MavHeader, msg: &MavMessage) -> Vec<u8> {
    match version {
        MavlinkVersion::V1 => {
            let mut raw = MAVLinkV1MessageRaw::new();
            raw.serialize_message(header, msg);
            raw.raw_bytes().to_vec()
        }
        MavlinkVersion::V2 => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, msg);
            raw.raw_bytes().to_vec()
        }
    }
}

/// One `.tlog` record: its timestamp (µs since the Unix epoch) and what its frame was.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    pub time_us: u64,
    pub frame: Result<Frame, Refusal>,
}

/// Reads a whole `.tlog`: each record's timestamp and frame. A record whose frame does not
/// start right after its timestamp is resynchronised on the next frame start, its bytes
/// counted once as `Garbage`; a record cut off at the end of the file is `Truncated`.
pub fn read_tlog(bytes: &[u8]) -> Vec<TlogRecord> {
    let mut out = Vec::new();
    let mut at = 0;
    let mut in_garbage = false;
    while at + 8 < bytes.len() {
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[at..at + 8]);
        let time_us = u64::from_be_bytes(ts);
        let body = &bytes[at + 8..];
        let (frame, used) = match parse_one(body) {
            Candidate::Frame(f, len) => (Ok(*f), 8 + len),
            Candidate::Incomplete => {
                out.push(TlogRecord {
                    time_us,
                    frame: Err(Refusal::Truncated),
                });
                return out;
            }
            // A frame whose length cannot be trusted (its bytes are wrong): counted once, then
            // the next record is searched for byte by byte.
            Candidate::Refused(
                r @ (Refusal::Garbage | Refusal::BadCrc | Refusal::UnsupportedFlags),
                _,
            ) => {
                if !in_garbage {
                    out.push(TlogRecord {
                        time_us,
                        frame: Err(r),
                    });
                    in_garbage = true;
                }
                at += 1;
                continue;
            }
            // Resyncing: an unknown id at an arbitrary offset is no record.
            Candidate::Refused(..) if in_garbage => {
                at += 1;
                continue;
            }
            Candidate::Refused(r, len) => (Err(r), 8 + len),
        };
        in_garbage = false;
        out.push(TlogRecord { time_us, frame });
        at += used;
    }
    if at < bytes.len() {
        out.push(TlogRecord {
            time_us: 0,
            frame: Err(Refusal::Truncated),
        });
    }
    out
}

/// Appends one `.tlog` record (timestamp, then the frame's bytes) to `out`.
pub fn write_tlog_record(out: &mut Vec<u8>, time_us: u64, frame: &[u8]) {
    out.extend_from_slice(&time_us.to_be_bytes());
    out.extend_from_slice(frame);
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::{LOCAL_POSITION_NED_DATA, MavMessage};

    use super::*;

    fn lpn(t: u32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: t,
            x: 1.5,
            y: -2.25,
            z: -3.0,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
        })
    }

    fn header(sys: u32) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: 1,
            sequence: 7,
        }
    }

    #[test]
    fn both_versions_round_trip_through_one_datagram() {
        let mut dg = encode(MavlinkVersion::V1, header(3), &lpn(10));
        dg.extend(encode(MavlinkVersion::V2, header(4), &lpn(20)));
        let got = parse_datagram(&dg);
        assert_eq!(got.len(), 2, "{got:?}");
        let f: Vec<&Frame> = got.iter().map(|r| r.as_ref().unwrap()).collect();
        assert_eq!((f[0].version, f[0].system_id), (MavlinkVersion::V1, 3));
        assert_eq!((f[1].version, f[1].system_id), (MavlinkVersion::V2, 4));
        match &f[1].msg {
            MavMessage::LOCAL_POSITION_NED(d) => assert_eq!((d.time_boot_ms, d.y), (20, -2.25)),
            other => panic!("{other:?}"),
        }
    }

    /// Each kind of bad bytes is named, and a good frame after it still arrives.
    #[test]
    fn every_bad_byte_is_counted_by_reason() {
        let good = encode(MavlinkVersion::V2, header(1), &lpn(1));
        let reasons = |bytes: &[u8]| -> Vec<&'static str> {
            parse_datagram(bytes)
                .iter()
                .map(|r| match r {
                    Ok(_) => "frame",
                    Err(e) => e.reason(),
                })
                .collect()
        };
        // Garbage, then a frame.
        let mut b = b"hello world".to_vec();
        b.extend(&good);
        assert_eq!(reasons(&b), ["garbage", "frame"]);
        // A bad CRC: one refusal, then resync onto the next frame.
        let mut bad = good.clone();
        let last = bad.len() - 1;
        bad[last] ^= 0xff;
        bad.extend(&good);
        assert_eq!(reasons(&bad), ["bad_crc", "frame"]);
        // A corrupt frame whose bytes hold a frame start (0xFE) is one refusal, not two.
        let mut fe = encode(MavlinkVersion::V2, header(0xFE), &lpn(0xFEFE));
        let last = fe.len() - 1;
        fe[last] ^= 0xff;
        assert_eq!(reasons(&fe), ["bad_crc"]);
        // Truncated.
        assert_eq!(reasons(&good[..good.len() - 3]), ["truncated_frame"]);
        // An id common does not define (ardupilotmega's 150..=230 range), with any CRC.
        let mut unknown = good.clone();
        unknown[7] = 200;
        unknown[8] = 0;
        unknown[9] = 0;
        unknown.extend(&good);
        assert_eq!(reasons(&unknown), ["unknown_message", "frame"]);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(512))]

        /// Any bytes: no panic, and every refusal is one of the named reasons.
        #[test]
        fn any_bytes_parse_without_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..600)) {
            for r in parse_datagram(&bytes) {
                if let Err(e) = r {
                    proptest::prop_assert!(!e.reason().is_empty());
                }
            }
            let mut p = StreamParser::default();
            for chunk in bytes.chunks(7) {
                let _ = p.push(chunk);
            }
        }

        /// Garbage of any bytes (0xFD/0xFE included) before a valid frame never hides it.
        #[test]
        fn garbage_never_hides_the_frame_after_it(
            first in 0u8..=0xFC,
            junk in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..300),
            t in proptest::prelude::any::<u32>(),
            v2 in proptest::prelude::any::<bool>(),
        ) {
            let version = if v2 { MavlinkVersion::V2 } else { MavlinkVersion::V1 };
            let mut bytes = vec![first];
            bytes.extend(&junk);
            bytes.extend(encode(version, header(9), &lpn(t)));
            let got = parse_datagram(&bytes);
            let found = got.iter().any(|r| matches!(r, Ok(f) if f.system_id == 9
                && matches!(&f.msg, MavMessage::LOCAL_POSITION_NED(d) if d.time_boot_ms == t)));
            proptest::prop_assert!(found, "{got:?}");
            // A stream holds a false start until its claimed length has arrived (at most one
            // frame, 280 bytes): the stream goes on here, as a live one does.
            bytes.extend([0u8; 300]);
            let mut p = StreamParser::default();
            let mut n = 0;
            for chunk in bytes.chunks(13) {
                n += p.push(chunk).iter().filter(|r| matches!(r, Ok(f) if f.system_id == 9)).count();
            }
            proptest::prop_assert!(n >= 1);
        }

        /// One byte of a valid frame changed: the frame is refused (its CRC-16 catches every
        /// single-byte error; a changed start byte makes no frame), never delivered altered.
        #[test]
        fn a_corrupted_byte_is_never_a_different_frame(
            x in proptest::prelude::any::<f32>(),
            t in proptest::prelude::any::<u32>(),
            v2 in proptest::prelude::any::<bool>(),
            at in 0usize..64,
            xor in 1u8..=255,
        ) {
            let version = if v2 { MavlinkVersion::V2 } else { MavlinkVersion::V1 };
            let msg = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t, x, y: 1.0, z: -1.0, vx: 0.0, vy: 0.0, vz: 0.0,
            });
            let good = encode(version, header(5), &msg);
            let mut bad = good.clone();
            let i = at % bad.len();
            bad[i] ^= xor;
            let got = parse_datagram(&bad);
            proptest::prop_assert!(got.iter().all(|r| r.is_err()), "byte {i} ^ {xor:#x} came through: {got:?}");
        }
    }

    #[test]
    fn a_stream_keeps_a_partial_frame_for_the_next_read() {
        let mut bytes = encode(MavlinkVersion::V1, header(1), &lpn(1));
        bytes.extend(encode(MavlinkVersion::V2, header(2), &lpn(2)));
        let mut p = StreamParser::default();
        let mut n = 0;
        for chunk in bytes.chunks(5) {
            n += p.push(chunk).iter().filter(|r| r.is_ok()).count();
        }
        assert_eq!((n, p.pending()), (2, 0));
    }

    /// The crate's own test vector (tests/log.tlog of rust-mavlink, copied under
    /// tests/fixtures/): 1426 frames, which the crate's test also counts, with timestamps that
    /// never go backwards.
    #[test]
    fn reads_the_crates_tlog_test_vector() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/rust-mavlink-log.tlog");
        let bytes = std::fs::read(&path).unwrap();
        let recs = read_tlog(&bytes);
        let framed = recs
            .iter()
            .filter(|r| matches!(r.frame, Ok(_) | Err(Refusal::UnknownMessage)))
            .count();
        assert_eq!(framed, 1426, "{:?}", &recs[..3]);
        assert!(recs.windows(2).all(|w| w[0].time_us <= w[1].time_us));
        assert!(recs.iter().all(|r| !matches!(
            r.frame,
            Err(Refusal::Garbage | Refusal::BadCrc | Refusal::Truncated)
        )));
    }

    #[test]
    fn tlog_records_round_trip() {
        let mut file = Vec::new();
        for (i, v) in [MavlinkVersion::V1, MavlinkVersion::V2]
            .into_iter()
            .enumerate()
        {
            write_tlog_record(
                &mut file,
                1_000_000 + i as u64,
                &encode(v, header(9), &lpn(i as u32)),
            );
        }
        let recs = read_tlog(&file);
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[1].time_us, 1_000_001);
        assert!(recs.iter().all(|r| r.frame.is_ok()));
    }
}
