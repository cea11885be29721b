//! A TensorBoard event-file writer with no dependencies, for the scalars of a run.
//!
//! An event file is a sequence of TFRecords, each holding one protobuf `Event`:
//!
//! ```text
//! record := u64 length (LE) | u32 masked_crc32c(length bytes) | data | u32 masked_crc32c(data)
//! Event   { double wall_time = 1; int64 step = 2; string file_version = 3; Summary summary = 5; }
//! Summary { repeated Value value = 1; }
//! Value   { string tag = 1; float simple_value = 2; }
//! ```
//!
//! The first event of a file carries `file_version = "brain.Event:2"`; every scalar is then one
//! event with one summary value. The protobuf is encoded by hand (varints and wire types) and
//! CRC32C is computed here from a table, so the learner needs no protobuf or CRC crate for it.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// The reflected Castagnoli polynomial.
const CASTAGNOLI: u32 = 0x82F6_3B78;

/// The byte-at-a-time lookup table of CRC32C, built at compile time.
const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ CASTAGNOLI
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC-32C (Castagnoli) of `data`.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc = CRC_TABLE[((crc ^ b as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// The masked CRC TFRecord stores (so that a CRC of data containing CRCs stays well mixed).
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    // ((crc >> 15) | (crc << 17)) + 0xa282ead8
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Protobuf wire types used here.
const WIRE_VARINT: u8 = 0;
const WIRE_FIXED64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_FIXED32: u8 = 5;

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8 & 0x7f) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_key(buf: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(buf, ((field as u64) << 3) | wire as u64);
}

fn put_bytes(buf: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(buf, field, WIRE_LEN);
    put_varint(buf, bytes.len() as u64);
    buf.extend_from_slice(bytes);
}

/// `Event` with wall time and step, and either a file version or one scalar summary value.
fn encode_event(wall_time: f64, step: i64, body: EventBody<'_>) -> Vec<u8> {
    let mut buf = Vec::with_capacity(64);
    put_key(&mut buf, 1, WIRE_FIXED64);
    buf.extend_from_slice(&wall_time.to_le_bytes());
    if step != 0 {
        put_key(&mut buf, 2, WIRE_VARINT);
        // int64 is encoded as the two's-complement u64 (negative steps take ten bytes).
        put_varint(&mut buf, step as u64);
    }
    match body {
        EventBody::FileVersion(v) => put_bytes(&mut buf, 3, v.as_bytes()),
        EventBody::Scalar { tag, value } => {
            let mut val = Vec::with_capacity(tag.len() + 8);
            put_bytes(&mut val, 1, tag.as_bytes());
            put_key(&mut val, 2, WIRE_FIXED32);
            val.extend_from_slice(&value.to_le_bytes());
            let mut summary = Vec::with_capacity(val.len() + 4);
            put_bytes(&mut summary, 1, &val);
            put_bytes(&mut buf, 5, &summary);
        }
    }
    buf
}

enum EventBody<'a> {
    FileVersion(&'a str),
    Scalar { tag: &'a str, value: f32 },
}

/// Frames `data` as one TFRecord.
fn write_record<W: Write>(w: &mut W, data: &[u8]) -> io::Result<()> {
    let len = (data.len() as u64).to_le_bytes();
    w.write_all(&len)?;
    w.write_all(&masked_crc32c(&len).to_le_bytes())?;
    w.write_all(data)?;
    w.write_all(&masked_crc32c(data).to_le_bytes())
}

fn now_secs() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// The host name for the file name: /etc/hostname, else "localhost".
fn hostname() -> String {
    std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty() && !s.contains(['/', '\\']))
        .unwrap_or_else(|| "localhost".into())
}

/// Writes scalars to a new TensorBoard event file in a directory.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `dir` if needed and a new file
    /// `events.out.tfevents.<unix_secs>.<hostname>.<pid>.maxent` in it, starting with the
    /// file-version event.
    pub fn create(dir: &Path) -> io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let secs = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let name = format!(
            "events.out.tfevents.{secs}.{}.{}.maxent",
            hostname(),
            std::process::id()
        );
        let path = dir.join(name);
        let mut w = Self {
            out: BufWriter::new(File::create(&path)?),
            path,
        };
        let data = encode_event(now_secs(), 0, EventBody::FileVersion("brain.Event:2"));
        write_record(&mut w.out, &data)?;
        w.flush()?;
        Ok(w)
    }

    /// The event file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one scalar `value` for `tag` at `step` (buffered; see [`EventWriter::flush`]).
    pub fn scalar(&mut self, tag: &str, step: i64, value: f32) -> io::Result<()> {
        let data = encode_event(now_secs(), step, EventBody::Scalar { tag, value });
        write_record(&mut self.out, &data)
    }

    /// Writes buffered events to the file.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

impl Drop for EventWriter {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    /// A decoded event: wall time, step, file version, and (tag, value) summary values.
    #[derive(Debug, Default)]
    struct Decoded {
        wall_time: f64,
        step: i64,
        file_version: Option<String>,
        values: Vec<(String, f32)>,
    }

    fn get_varint(b: &[u8], i: &mut usize) -> u64 {
        let mut v = 0u64;
        let mut shift = 0;
        loop {
            let byte = b[*i];
            *i += 1;
            v |= ((byte & 0x7f) as u64) << shift;
            if byte & 0x80 == 0 {
                return v;
            }
            shift += 7;
        }
    }

    /// Splits a message into (field, wire, payload) with the payload's raw bytes.
    fn fields(b: &[u8]) -> Vec<(u32, u8, &[u8])> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < b.len() {
            let key = get_varint(b, &mut i);
            let (field, wire) = ((key >> 3) as u32, (key & 7) as u8);
            let start = i;
            match wire {
                WIRE_VARINT => {
                    get_varint(b, &mut i);
                }
                WIRE_FIXED64 => i += 8,
                WIRE_FIXED32 => i += 4,
                WIRE_LEN => {
                    let n = get_varint(b, &mut i) as usize;
                    out.push((field, wire, &b[i..i + n]));
                    i += n;
                    continue;
                }
                w => panic!("unexpected wire type {w}"),
            }
            out.push((field, wire, &b[start..i]));
        }
        out
    }

    fn decode_event(b: &[u8]) -> Decoded {
        let mut e = Decoded::default();
        for (field, wire, p) in fields(b) {
            match (field, wire) {
                (1, WIRE_FIXED64) => e.wall_time = f64::from_le_bytes(p.try_into().unwrap()),
                (2, WIRE_VARINT) => e.step = get_varint(p, &mut 0) as i64,
                (3, WIRE_LEN) => e.file_version = Some(String::from_utf8(p.to_vec()).unwrap()),
                (5, WIRE_LEN) => {
                    for (f, w, v) in fields(p) {
                        assert_eq!((f, w), (1, WIRE_LEN));
                        let (mut tag, mut value) = (String::new(), f32::NAN);
                        for (vf, vw, vp) in fields(v) {
                            match (vf, vw) {
                                (1, WIRE_LEN) => tag = String::from_utf8(vp.to_vec()).unwrap(),
                                (2, WIRE_FIXED32) => {
                                    value = f32::from_le_bytes(vp.try_into().unwrap())
                                }
                                other => panic!("unexpected Value field {other:?}"),
                            }
                        }
                        e.values.push((tag, value));
                    }
                }
                other => panic!("unexpected Event field {other:?}"),
            }
        }
        e
    }

    /// Reads every TFRecord of a file, checking both CRCs of each.
    fn read_records(bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < bytes.len() {
            let len_bytes = &bytes[i..i + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
            let len_crc = u32::from_le_bytes(bytes[i + 8..i + 12].try_into().unwrap());
            assert_eq!(len_crc, masked_crc32c(len_bytes), "length CRC");
            let data = &bytes[i + 12..i + 12 + len];
            let data_crc =
                u32::from_le_bytes(bytes[i + 12 + len..i + 16 + len].try_into().unwrap());
            assert_eq!(data_crc, masked_crc32c(data), "data CRC");
            out.push(data.to_vec());
            i += 16 + len;
        }
        assert_eq!(i, bytes.len());
        out
    }

    #[test]
    fn scalars_read_back() {
        let dir = std::env::temp_dir().join(format!("maxent-tb-test-{}", std::process::id()));
        let scalars = [
            ("rollout/ep_rew_mean", 100i64, -1234.5f32),
            ("train/critic_loss", 200, 0.125),
            ("train/ent_coef", 300, 1e-3),
            ("time/fps", 1 << 40, 987.0),
            ("eval/mean_reward", 0, -0.0),
        ];
        let path = {
            let mut w = EventWriter::create(&dir).unwrap();
            for (tag, step, value) in scalars {
                w.scalar(tag, step, value).unwrap();
            }
            w.flush().unwrap();
            w.path().to_path_buf()
        };
        let name = path.file_name().unwrap().to_str().unwrap().to_string();
        assert!(name.starts_with("events.out.tfevents."), "{name}");
        assert!(
            name.ends_with(&format!(".{}.maxent", std::process::id())),
            "{name}"
        );

        let records = read_records(&std::fs::read(&path).unwrap());
        assert_eq!(records.len(), 1 + scalars.len());
        let events: Vec<Decoded> = records.iter().map(|r| decode_event(r)).collect();
        assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
        assert!(events[0].values.is_empty());
        let now = now_secs();
        for (e, (tag, step, value)) in events[1..].iter().zip(scalars) {
            assert!(
                e.wall_time > now - 60.0 && e.wall_time <= now,
                "{}",
                e.wall_time
            );
            assert_eq!(e.step, step);
            assert_eq!(e.file_version, None);
            assert_eq!(e.values.len(), 1);
            assert_eq!(e.values[0].0, tag);
            assert_eq!(e.values[0].1.to_bits(), value.to_bits());
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn varints_and_negative_steps() {
        let mut b = Vec::new();
        put_varint(&mut b, 300);
        assert_eq!(b, [0xac, 0x02]);
        let e = decode_event(&encode_event(
            1.5,
            -2,
            EventBody::Scalar {
                tag: "x",
                value: 2.0,
            },
        ));
        assert_eq!((e.wall_time, e.step), (1.5, -2));
        assert_eq!(e.values, vec![("x".to_string(), 2.0)]);
    }
}
