//! A bounds check of MCAP records before the `mcap` crate parses them. That crate (through
//! binrw) reserves a string's or a chunk's claimed length before reading it, so a damaged or
//! hostile file — a few bytes claiming a 3 GB string — makes it allocate gigabytes and the
//! process abort (found by the `salvage` fuzz target). Every length-prefixed field of every
//! record type is checked here against the bytes it sits in, and a compressed chunk's
//! claimed size against [`MAX_CHUNK_BYTES`] (its records are checked after decompression).

/// The largest uncompressed chunk accepted. The recorder writes chunks of a few MB.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// The MCAP magic at both ends of a file.
pub const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Why a record may not be handed to the parser.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("record at byte {offset} (opcode {opcode:#04x}): {what}")]
pub struct Unsafe {
    pub offset: u64,
    pub opcode: u8,
    pub what: String,
}

/// The part of a record body being checked.
struct Body<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Body<'a> {
    fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8], String> {
        let n = usize::try_from(n).map_err(|_| format!("{what}: length {n} overflows"))?;
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| {
                format!(
                    "{what}: {n} bytes claimed, {} left in the record",
                    self.b.len() - self.at
                )
            })?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn skip(&mut self, n: u64) -> Result<(), String> {
        self.take(n, "a fixed field").map(|_| ())
    }

    fn u32(&mut self, what: &str) -> Result<u32, String> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self, what: &str) -> Result<u64, String> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A u32-prefixed string (or byte array).
    fn string(&mut self, what: &str) -> Result<(), String> {
        let len = self.u32(what)?;
        self.take(u64::from(len), what).map(|_| ())
    }

    /// A u32-byte-length map of strings to strings.
    fn string_map(&mut self, what: &str) -> Result<(), String> {
        let len = self.u32(what)?;
        let mut inner = Body {
            b: self.take(u64::from(len), what)?,
            at: 0,
        };
        while inner.at < inner.b.len() {
            inner.string(what)?;
            inner.string(what)?;
        }
        Ok(())
    }

    /// A u32-byte-length array of fixed-size entries (a map of ids to offsets, an index).
    fn fixed_array(&mut self, what: &str) -> Result<(), String> {
        let len = self.u32(what)?;
        self.take(u64::from(len), what).map(|_| ())
    }
}

/// Checks one record's body (without its opcode and length); for a chunk, every record
/// inside it too.
pub fn check_body(opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut b = Body { b: body, at: 0 };
    match opcode {
        // Header: profile, library.
        0x01 => {
            b.string("profile")?;
            b.string("library")
        }
        // Schema: id, name, encoding, data.
        0x03 => {
            b.skip(2)?;
            b.string("schema name")?;
            b.string("schema encoding")?;
            b.string("schema data")
        }
        // Channel: id, schema id, topic, message encoding, metadata.
        0x04 => {
            b.skip(4)?;
            b.string("topic")?;
            b.string("message encoding")?;
            b.string_map("channel metadata")
        }
        0x06 => check_chunk(&mut b),
        // Message index: channel id, (time, offset) entries.
        0x07 => {
            b.skip(2)?;
            b.fixed_array("message index")
        }
        // Chunk index: times, offset, length, per-channel offsets, index length,
        // compression, sizes.
        0x08 => {
            b.skip(32)?;
            b.fixed_array("message index offsets")?;
            b.skip(8)?;
            b.string("compression")?;
            b.skip(16)
        }
        // Attachment: times, name, media type, data, crc.
        0x09 => {
            b.skip(16)?;
            b.string("attachment name")?;
            b.string("media type")?;
            let len = b.u64("attachment data")?;
            b.take(len, "attachment data")?;
            b.skip(4)
        }
        // Attachment index: offset, length, times, size, name, media type.
        0x0A => {
            b.skip(40)?;
            b.string("attachment name")?;
            b.string("media type")
        }
        // Statistics: counts, times, per-channel counts.
        0x0B => {
            b.skip(42)?;
            b.fixed_array("channel message counts")
        }
        // Metadata: name, map.
        0x0C => {
            b.string("metadata name")?;
            b.string_map("metadata")
        }
        // Metadata index: offset, length, name.
        0x0D => {
            b.skip(16)?;
            b.string("metadata name")
        }
        // Footer, message, summary offset, data end and unknown records carry no length
        // the parser trusts beyond the record's own.
        _ => Ok(()),
    }
}

fn check_chunk(b: &mut Body<'_>) -> Result<(), String> {
    b.skip(16)?;
    let uncompressed = b.u64("uncompressed size")?;
    b.skip(4)?;
    let len = b.u32("compression")?;
    let compression = b.take(u64::from(len), "compression")?.to_vec();
    let records_len = b.u64("chunk records")?;
    let records = b.take(records_len, "chunk records")?;
    if uncompressed > MAX_CHUNK_BYTES {
        return Err(format!(
            "the chunk claims {uncompressed} bytes uncompressed; at most {MAX_CHUNK_BYTES} are read"
        ));
    }
    let inner = match compression.as_slice() {
        b"" => std::borrow::Cow::Borrowed(records),
        b"zstd" => std::borrow::Cow::Owned(
            zstd::bulk::decompress(records, uncompressed as usize)
                .map_err(|e| format!("the zstd chunk does not decompress: {e}"))?,
        ),
        b"lz4" => {
            use std::io::Read as _;
            let mut out = Vec::new();
            lz4::Decoder::new(records)
                .and_then(|d| d.take(uncompressed + 1).read_to_end(&mut out))
                .map_err(|e| format!("the lz4 chunk does not decompress: {e}"))?;
            std::borrow::Cow::Owned(out)
        }
        other => {
            return Err(format!(
                "unknown chunk compression {:?}",
                String::from_utf8_lossy(other)
            ));
        }
    };
    if inner.len() as u64 != uncompressed {
        return Err(format!(
            "the chunk holds {} bytes uncompressed, not the {uncompressed} it claims",
            inner.len()
        ));
    }
    // A chunk's records fill it exactly: one cut short inside it is damage, not a tail.
    walk(&inner, 0, true)
        .map(|_| ())
        .map_err(|u| format!("inside the chunk at byte {}: {}", u.offset, u.what))
}

/// Checks the records of `buf` from `start` (past the magic of a file, 0 in a chunk) up to the
/// last complete one: the offset just past the last record that passed, or the first that did
/// not. Records cut short at the end are left out, not refused.
pub fn check_records(buf: &[u8], start: usize) -> Result<usize, Unsafe> {
    walk(buf, start, false)
}

/// [`check_records`]; `exact`: a record cut short is refused too (inside a chunk).
fn walk(buf: &[u8], start: usize, exact: bool) -> Result<usize, Unsafe> {
    let mut at = start;
    while at < buf.len() {
        let Some(head) = buf.get(at..at + 9) else {
            if exact {
                return Err(cut_short(at, buf));
            }
            break;
        };
        let opcode = head[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(len);
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
            .filter(|&e| e <= buf.len())
        else {
            if exact {
                return Err(cut_short(at, buf));
            }
            break;
        };
        check_body(opcode, &buf[at + 9..end]).map_err(|what| Unsafe {
            offset: at as u64,
            opcode,
            what,
        })?;
        at = end;
    }
    Ok(at)
}

fn cut_short(at: usize, buf: &[u8]) -> Unsafe {
    Unsafe {
        offset: at as u64,
        opcode: buf[at],
        what: format!("a record cut short ({} bytes left)", buf.len() - at),
    }
}

/// The length of the prefix of a file (magic included) whose complete records are all safe to
/// parse: up to the first unsafe record, or to the end of the last complete one.
pub fn safe_prefix(file: &[u8]) -> (usize, Option<Unsafe>) {
    if !file.starts_with(MAGIC) {
        return (0, None);
    }
    match check_records(file, MAGIC.len()) {
        Ok(end) => (end, None),
        // Everything before the unsafe record passed.
        Err(u) => (usize::try_from(u.offset).unwrap_or(MAGIC.len()), Some(u)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend((body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn a_string_longer_than_its_record_is_refused_before_parsing() {
        let mut file = MAGIC.to_vec();
        let good = [string(b"episode_start"), 0u32.to_le_bytes().to_vec()].concat();
        file.extend(record(0x0C, &good));
        let ok_end = file.len();
        // A metadata name claiming ~3 GB in a 12-byte record.
        let bad = [0xb2d0_0000u32.to_le_bytes().to_vec(), b"abcdefgh".to_vec()].concat();
        file.extend(record(0x0C, &bad));
        let (end, why) = safe_prefix(&file);
        assert_eq!(end, ok_end);
        let why = why.expect("refused");
        assert_eq!(why.opcode, 0x0C);
        assert!(why.what.contains("metadata name"), "{why}");
    }

    #[test]
    fn a_chunk_claiming_too_much_uncompressed_is_refused() {
        let mut body = vec![0u8; 16];
        body.extend((MAX_CHUNK_BYTES + 1).to_le_bytes());
        body.extend(0u32.to_le_bytes());
        body.extend(string(b"zstd"));
        body.extend(4u64.to_le_bytes());
        body.extend([1, 2, 3, 4]);
        let file = [MAGIC.to_vec(), record(0x06, &body)].concat();
        let (end, why) = safe_prefix(&file);
        assert_eq!(end, MAGIC.len());
        assert!(why.expect("refused").what.contains("uncompressed"));
    }

    #[test]
    fn a_record_cut_short_inside_a_chunk_is_refused() {
        // An uncompressed chunk whose one record claims more than the chunk holds (mcap 0.26
        // panicked slicing it; found by the salvage and mcap_index fuzz targets).
        let inner = [0x05u8, 40, 0, 0, 0, 0, 0, 0, 0, 1, 2];
        let mut body = vec![0u8; 16];
        body.extend((inner.len() as u64).to_le_bytes());
        body.extend(0u32.to_le_bytes());
        body.extend(string(b""));
        body.extend((inner.len() as u64).to_le_bytes());
        body.extend(inner);
        let file = [MAGIC.to_vec(), record(0x06, &body)].concat();
        let (end, why) = safe_prefix(&file);
        assert_eq!(end, MAGIC.len());
        assert!(why.expect("refused").what.contains("cut short"));
    }

    #[test]
    fn records_cut_short_are_left_out_not_refused() {
        let good = record(0x0C, &[string(b"m"), 0u32.to_le_bytes().to_vec()].concat());
        let mut file = [MAGIC.to_vec(), good.clone()].concat();
        let whole = file.len();
        file.extend(&good[..5]);
        assert_eq!(safe_prefix(&file), (whole, None));
    }
}
