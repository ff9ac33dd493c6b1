//! The dashboard's MCAP index reader on a file it did not write: the footer, summary and
//! metadata records, then every chunk decoded and every message decoded by its channel's
//! encoding (images also turned into the JPEG the frame view serves), and the time queries
//! the episode views make.

use taco_web::frames;
use taco_web::mcap_index::{IndexError, McapIndex, ReadAt, spread};

/// A file in memory, read as the dashboard reads a local file (short only at its end).
struct Bytes<'a>(&'a [u8]);

impl ReadAt for Bytes<'_> {
    fn byte_len(&self) -> Result<u64, IndexError> {
        Ok(self.0.len() as u64)
    }

    fn read_at(&self, offset: u64, len: u64) -> Result<Vec<u8>, IndexError> {
        let from = usize::try_from(offset).map_or(self.0.len(), |o| o.min(self.0.len()));
        let to = usize::try_from(len)
            .ok()
            .and_then(|l| from.checked_add(l))
            .map_or(self.0.len(), |t| t.min(self.0.len()));
        Ok(self.0[from..to].to_vec())
    }
}

pub fn run(data: &[u8]) {
    let file = Bytes(data);
    let Ok(index) = McapIndex::read(&file) else {
        return;
    };
    let ids: Vec<u16> = index.channels.keys().copied().collect();
    let mid = index.start_ns / 2 + index.end_ns / 2;
    for &id in &ids {
        let before: Vec<usize> = index.chunks_before(id, mid).collect();
        let after: Vec<usize> = index.chunks_after(id, mid).collect();
        for i in before.into_iter().chain(after) {
            assert!(
                i < index.chunk_count(),
                "chunk {i} of {}",
                index.chunk_count()
            );
            let _ = index.message_index_span(i, id);
        }
    }
    let picks = spread(&index.chunks_with(&ids, index.start_ns, index.end_ns), 64);
    for i in picks {
        let Ok(messages) = index.decode_chunk(&file, i) else {
            continue;
        };
        for m in messages {
            let Some(c) = index.channels.get(&m.channel_id) else {
                continue;
            };
            // As the episode views name a channel's encoding.
            let encoding = c
                .metadata
                .get(taco_dataset::episode::ZENOH_ENCODING_KEY)
                .cloned()
                .unwrap_or_else(|| format!("application/protobuf;{}", c.schema));
            let _ = taco_proto::decode_any(&encoding, &m.data);
            if c.schema.ends_with("Image") {
                let range = frames::depth_range_of(&encoding, &m.data).unwrap_or_default();
                let _ = frames::to_jpeg(&encoding, &m.data, range);
            }
        }
    }
}
