//! Parquet tables as other projects' readers expect them (pyarrow, Hugging Face `datasets`,
//! pandas): a few column types written with the `parquet` crate's column writers, one row
//! group per file, zstd-compressed. Lists use the standard three-level `LIST` layout, so
//! pyarrow reads `list<element>` columns without an Arrow schema in the file.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::basic::{Compression, LogicalType, Repetition, Type as PhysicalType, ZstdLevel};
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, FloatType, Int64Type};
use parquet::errors::ParquetError;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;

/// One column's values, one entry per row (lists: `width` values per row, flattened).
#[derive(Debug, Clone, PartialEq)]
pub enum Column {
    Int64(Vec<i64>),
    Float32(Vec<f32>),
    Float64(Vec<f64>),
    Text(Vec<String>),
    /// `width` float32 values per row.
    Float32List {
        width: usize,
        values: Vec<f32>,
    },
    /// `width` float64 values per row.
    Float64List {
        width: usize,
        values: Vec<f64>,
    },
    /// `width` int64 values per row.
    Int64List {
        width: usize,
        values: Vec<i64>,
    },
    /// Three channels per row as a (3, 1, 1) nested list, LeRobot's image statistics.
    Float64Channels(Vec<[f64; 3]>),
    /// Any number of strings per row.
    TextList(Vec<Vec<String>>),
}

impl Column {
    fn rows(&self) -> usize {
        match self {
            Self::Int64(v) => v.len(),
            Self::Float32(v) => v.len(),
            Self::Float64(v) => v.len(),
            Self::Text(v) => v.len(),
            Self::Float32List { width, values } => values.len().checked_div(*width).unwrap_or(0),
            Self::Float64List { width, values } => values.len().checked_div(*width).unwrap_or(0),
            Self::Int64List { width, values } => values.len().checked_div(*width).unwrap_or(0),
            Self::Float64Channels(v) => v.len(),
            Self::TextList(v) => v.len(),
        }
    }
}

/// Named columns of equal length, and key-value metadata for the file footer.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    pub columns: Vec<(String, Column)>,
    pub metadata: Vec<(String, String)>,
}

/// Why a table could not be written.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("writing {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("writing {path}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: ParquetError,
    },
    #[error("{path}: column {column} has {rows} rows, the table {expected}")]
    Ragged {
        path: PathBuf,
        column: String,
        rows: usize,
        expected: usize,
    },
}

impl Table {
    pub fn push(&mut self, name: impl Into<String>, column: Column) {
        self.columns.push((name.into(), column));
    }

    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, |(_, c)| c.rows())
    }

    /// Writes the table to `path` (created or replaced).
    pub fn write(&self, path: &Path) -> Result<(), TableError> {
        let expected = self.rows();
        for (name, c) in &self.columns {
            let ragged = match c {
                Column::Float32List { width, values } => {
                    *width == 0 || values.len() != expected * width
                }
                Column::Float64List { width, values } => {
                    *width == 0 || values.len() != expected * width
                }
                Column::Int64List { width, values } => {
                    *width == 0 || values.len() != expected * width
                }
                c => c.rows() != expected,
            };
            if ragged {
                return Err(TableError::Ragged {
                    path: path.to_owned(),
                    column: name.clone(),
                    rows: c.rows(),
                    expected,
                });
            }
        }
        let parquet_err = |source| TableError::Parquet {
            path: path.to_owned(),
            source,
        };
        let schema = self.schema().map_err(parquet_err)?;
        let metadata = self
            .metadata
            .iter()
            .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
            .collect::<Vec<_>>();
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::default()))
            .set_key_value_metadata((!metadata.is_empty()).then_some(metadata))
            .build();
        let file = File::create(path).map_err(|source| TableError::Io {
            path: path.to_owned(),
            source,
        })?;
        let mut writer = SerializedFileWriter::new(file, Arc::new(schema), Arc::new(props))
            .map_err(parquet_err)?;
        let mut group = writer.next_row_group().map_err(parquet_err)?;
        for (_, column) in &self.columns {
            let Some(mut w) = group.next_column().map_err(parquet_err)? else {
                break;
            };
            write_column(&mut w, column).map_err(parquet_err)?;
            w.close().map_err(parquet_err)?;
        }
        group.close().map_err(parquet_err)?;
        let file = writer.into_inner().map_err(parquet_err)?;
        file.sync_all().map_err(|source| TableError::Io {
            path: path.to_owned(),
            source,
        })
    }

    fn schema(&self) -> Result<Type, ParquetError> {
        let mut fields = Vec::with_capacity(self.columns.len());
        for (name, column) in &self.columns {
            let field = match column {
                Column::Int64(_) => primitive(name, PhysicalType::INT64, None)?,
                Column::Float32(_) => primitive(name, PhysicalType::FLOAT, None)?,
                Column::Float64(_) => primitive(name, PhysicalType::DOUBLE, None)?,
                Column::Text(_) => {
                    primitive(name, PhysicalType::BYTE_ARRAY, Some(LogicalType::String))?
                }
                Column::Float32List { .. } => {
                    list(name, primitive("element", PhysicalType::FLOAT, None)?)?
                }
                Column::Float64List { .. } => {
                    list(name, primitive("element", PhysicalType::DOUBLE, None)?)?
                }
                Column::Int64List { .. } => {
                    list(name, primitive("element", PhysicalType::INT64, None)?)?
                }
                Column::Float64Channels(_) => {
                    let leaf = primitive("element", PhysicalType::DOUBLE, None)?;
                    list(name, list("element", list("element", leaf)?)?)?
                }
                Column::TextList(_) => list(
                    name,
                    primitive(
                        "element",
                        PhysicalType::BYTE_ARRAY,
                        Some(LogicalType::String),
                    )?,
                )?,
            };
            fields.push(Arc::new(field));
        }
        Type::group_type_builder("schema")
            .with_fields(fields)
            .build()
    }
}

fn primitive(
    name: &str,
    physical: PhysicalType,
    logical: Option<LogicalType>,
) -> Result<Type, ParquetError> {
    Type::primitive_type_builder(name, physical)
        .with_repetition(Repetition::REQUIRED)
        .with_logical_type(logical)
        .build()
}

/// `required group name (LIST) { repeated group list { required element } }`.
fn list(name: &str, element: Type) -> Result<Type, ParquetError> {
    let repeated = Type::group_type_builder("list")
        .with_repetition(Repetition::REPEATED)
        .with_fields(vec![Arc::new(element)])
        .build()?;
    Type::group_type_builder(name)
        .with_repetition(Repetition::REQUIRED)
        .with_logical_type(Some(LogicalType::List))
        .with_fields(vec![Arc::new(repeated)])
        .build()
}

/// Definition and repetition levels of lists of `lens[i]` elements (an empty list: one level
/// pair with definition 0 and no value).
fn list_levels(lens: impl Iterator<Item = usize>) -> (Vec<i16>, Vec<i16>) {
    let (mut def, mut rep) = (Vec::new(), Vec::new());
    for n in lens {
        if n == 0 {
            def.push(0);
            rep.push(0);
        }
        for i in 0..n {
            def.push(1);
            rep.push(i16::from(i > 0));
        }
    }
    (def, rep)
}

fn write_column(
    w: &mut parquet::file::writer::SerializedColumnWriter<'_>,
    column: &Column,
) -> Result<(), ParquetError> {
    match column {
        Column::Int64(v) => {
            w.typed::<Int64Type>().write_batch(v, None, None)?;
        }
        Column::Float32(v) => {
            w.typed::<FloatType>().write_batch(v, None, None)?;
        }
        Column::Float64(v) => {
            w.typed::<DoubleType>().write_batch(v, None, None)?;
        }
        Column::Text(v) => {
            let bytes: Vec<ByteArray> = v.iter().map(|s| ByteArray::from(s.as_str())).collect();
            w.typed::<ByteArrayType>().write_batch(&bytes, None, None)?;
        }
        Column::Float32List { width, values } => {
            let rows = values.len() / width;
            let (def, rep) = list_levels(std::iter::repeat_n(*width, rows));
            w.typed::<FloatType>()
                .write_batch(values, Some(&def), Some(&rep))?;
        }
        Column::Float64List { width, values } => {
            let (def, rep) = list_levels(std::iter::repeat_n(*width, values.len() / width));
            w.typed::<DoubleType>()
                .write_batch(values, Some(&def), Some(&rep))?;
        }
        Column::Int64List { width, values } => {
            let (def, rep) = list_levels(std::iter::repeat_n(*width, values.len() / width));
            w.typed::<Int64Type>()
                .write_batch(values, Some(&def), Some(&rep))?;
        }
        Column::Float64Channels(v) => {
            // Three required lists deep, each leaf list and middle list holding one element:
            // every value is fully defined (3); a row starts at repetition 0, the next
            // channel repeats the outer list (1).
            let values: Vec<f64> = v.iter().flatten().copied().collect();
            let def = vec![3; values.len()];
            let rep: Vec<i16> = (0..values.len()).map(|i| i16::from(i % 3 != 0)).collect();
            w.typed::<DoubleType>()
                .write_batch(&values, Some(&def), Some(&rep))?;
        }
        Column::TextList(v) => {
            let (def, rep) = list_levels(v.iter().map(Vec::len));
            let bytes: Vec<ByteArray> = v
                .iter()
                .flatten()
                .map(|s| ByteArray::from(s.as_str()))
                .collect();
            w.typed::<ByteArrayType>()
                .write_batch(&bytes, Some(&def), Some(&rep))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn list_levels_mark_each_row_start_and_empty_lists() {
        let (def, rep) = list_levels([2, 0, 1].into_iter());
        assert_eq!(def, [1, 1, 0, 1]);
        assert_eq!(rep, [0, 1, 0, 0]);
    }

    #[test]
    fn a_ragged_table_is_refused_before_anything_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let mut t = Table::default();
        t.push("a", Column::Int64(vec![1, 2]));
        t.push(
            "b",
            Column::Float32List {
                width: 3,
                values: vec![0.0; 5],
            },
        );
        assert!(matches!(t.write(&path), Err(TableError::Ragged { .. })));
        assert!(!path.exists());
    }
}
