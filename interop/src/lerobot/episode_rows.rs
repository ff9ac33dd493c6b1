//! What one exported episode adds: its rows of the data files, column by column, and its
//! camera streams on their way to the encoders (with their pixel statistics).

use std::collections::BTreeMap;
use std::path::Path;

use taco_dataset::frames::{Pixels, decode_wire};

use super::ExportArgs;
use super::meta::{self, PixelStats};
use super::video::Encoder;
use crate::parquet_table::{Column, Table};

/// The rows of the data files, column by column.
#[derive(Debug, Default)]
pub(super) struct DataColumns {
    pub(super) state: Vec<f32>,
    pub(super) env: Vec<f32>,
    pub(super) action: Vec<f32>,
    pub(super) timestamp: Vec<f32>,
    pub(super) frame_index: Vec<i64>,
    pub(super) episode_index: Vec<i64>,
    pub(super) index: Vec<i64>,
    pub(super) task_index: Vec<i64>,
}

impl DataColumns {
    pub(super) fn rows(&self) -> usize {
        self.index.len()
    }

    pub(super) fn table(&mut self, env_dims: usize) -> Table {
        let mut t = Table::default();
        t.push(
            "observation.state",
            Column::Float32List {
                width: taco_proto::conventions::ROBOT_OBS_DIM,
                values: std::mem::take(&mut self.state),
            },
        );
        if env_dims > 0 {
            t.push(
                "observation.environment_state",
                Column::Float32List {
                    width: env_dims,
                    values: std::mem::take(&mut self.env),
                },
            );
        }
        t.push(
            "action",
            Column::Float32List {
                width: 7,
                values: std::mem::take(&mut self.action),
            },
        );
        t.push(
            "timestamp",
            Column::Float32(std::mem::take(&mut self.timestamp)),
        );
        for (name, col) in [
            ("frame_index", &mut self.frame_index),
            ("episode_index", &mut self.episode_index),
            ("index", &mut self.index),
            ("task_index", &mut self.task_index),
        ] {
            t.push(name, Column::Int64(std::mem::take(col)));
        }
        t
    }
}

/// What the derived file's reader takes from its callback.
pub(super) type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// One episode's camera streams while its derived file is read.
pub(super) struct Streams<'a> {
    pub(super) dir: &'a Path,
    pub(super) args: &'a ExportArgs,
    pub(super) index: usize,
    pub(super) encoders: BTreeMap<String, Encoder>,
    pub(super) left_out: &'a mut Vec<String>,
    pub(super) pixel_stats: &'a mut BTreeMap<String, PixelStats>,
}

impl Streams<'_> {
    pub(super) fn frame(
        &mut self,
        stream: &str,
        seq: u64,
        encoding: &str,
        data: &[u8],
    ) -> Result<Option<(String, u32, u32)>, BoxError> {
        let Some(camera) = stream.strip_suffix("/rgb") else {
            if !self.left_out.iter().any(|s| s == stream) {
                self.left_out.push(stream.to_owned());
            }
            return Ok(None);
        };
        let key = format!("observation.images.{camera}");
        let (width, height, rgb) = match decode_wire(encoding, data, false)?.0 {
            Pixels::Rgb {
                width,
                height,
                data,
            } => (width, height, data),
            Pixels::Depth { .. } => return Err(format!("{stream} holds depth").into()),
        };
        let mut new = None;
        if !self.encoders.contains_key(&key) {
            let rel = meta::chunk_file_path(&format!("videos/{key}"), self.index, "mp4");
            let path = self.dir.join(rel);
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent)?;
            }
            let enc = Encoder::start(
                &self.args.ffmpeg,
                &path,
                width,
                height,
                self.args.rate_hz,
                self.args.video,
            )?;
            self.encoders.insert(key.clone(), enc);
            new = Some((key.clone(), width, height));
        }
        let enc = self.encoders.get_mut(&key).ok_or("encoder vanished")?;
        if seq != enc.frames() {
            return Err(format!(
                "{stream}: frame of step {seq} where step {} was due",
                enc.frames()
            )
            .into());
        }
        enc.push(&rgb)?;
        self.pixel_stats.entry(key).or_default().add(&rgb);
        Ok(new)
    }
}
