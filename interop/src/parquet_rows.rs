//! Reading other projects' parquet files row by row, through the `parquet` crate's record API
//! (no Arrow): what `taco import` needs of LeRobot's tables — integers, floats, strings and
//! lists of them, by column name. Files written by pyarrow (snappy, LeRobot's default) and by
//! taco's own writer (zstd) both read.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use parquet::errors::ParquetError;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;

/// Why a table could not be read, or a value in it is not what the reader needs.
#[derive(Debug, thiserror::Error)]
pub enum RowsError {
    #[error("opening {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("reading {path}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: ParquetError,
    },
    #[error("{path}, row {row}: column {column} is missing")]
    Missing {
        path: PathBuf,
        row: usize,
        column: String,
    },
    #[error("{path}, row {row}: column {column} holds {found}, not {wanted}")]
    Type {
        path: PathBuf,
        row: usize,
        column: String,
        found: String,
        wanted: &'static str,
    },
}

/// One row: its columns by name, and where it came from (for errors).
#[derive(Debug, Clone)]
pub struct Row {
    path: PathBuf,
    index: usize,
    fields: BTreeMap<String, Field>,
}

/// Every row of a parquet file, in order.
pub fn read(path: &Path) -> Result<Vec<Row>, RowsError> {
    let file = File::open(path).map_err(|source| RowsError::Io {
        path: path.to_owned(),
        source,
    })?;
    let parquet = |source| RowsError::Parquet {
        path: path.to_owned(),
        source,
    };
    let reader = SerializedFileReader::new(file).map_err(parquet)?;
    let mut rows = Vec::new();
    for (index, row) in reader.get_row_iter(None).map_err(parquet)?.enumerate() {
        let row = row.map_err(parquet)?;
        rows.push(Row {
            path: path.to_owned(),
            index,
            fields: row.into_columns().into_iter().collect(),
        });
    }
    Ok(rows)
}

impl Row {
    pub fn has(&self, column: &str) -> bool {
        self.fields
            .get(column)
            .is_some_and(|f| !matches!(f, Field::Null))
    }

    pub fn columns(&self) -> impl Iterator<Item = &str> {
        self.fields.keys().map(String::as_str)
    }

    fn get(&self, column: &str) -> Result<&Field, RowsError> {
        self.fields.get(column).ok_or_else(|| RowsError::Missing {
            path: self.path.clone(),
            row: self.index,
            column: column.to_owned(),
        })
    }

    fn wrong(&self, column: &str, found: &Field, wanted: &'static str) -> RowsError {
        RowsError::Type {
            path: self.path.clone(),
            row: self.index,
            column: column.to_owned(),
            found: format!("{found:?}").chars().take(80).collect(),
            wanted,
        }
    }

    /// An integer column of any width.
    pub fn int(&self, column: &str) -> Result<i64, RowsError> {
        let f = self.get(column)?;
        integer(f).ok_or_else(|| self.wrong(column, f, "an integer"))
    }

    /// A floating-point (or integer) column as f64.
    pub fn float(&self, column: &str) -> Result<f64, RowsError> {
        let f = self.get(column)?;
        number(f).ok_or_else(|| self.wrong(column, f, "a number"))
    }

    pub fn text(&self, column: &str) -> Result<String, RowsError> {
        match self.get(column)? {
            Field::Str(s) => Ok(s.clone()),
            f => Err(self.wrong(column, f, "a string")),
        }
    }

    /// A list of numbers, each as f64 (float32 values convert exactly).
    pub fn floats(&self, column: &str) -> Result<Vec<f64>, RowsError> {
        let f = self.get(column)?;
        let Field::ListInternal(list) = f else {
            return Err(self.wrong(column, f, "a list of numbers"));
        };
        list.elements()
            .iter()
            .map(|e| number(e).ok_or_else(|| self.wrong(column, e, "a number")))
            .collect()
    }

    pub fn texts(&self, column: &str) -> Result<Vec<String>, RowsError> {
        let f = self.get(column)?;
        let Field::ListInternal(list) = f else {
            return Err(self.wrong(column, f, "a list of strings"));
        };
        list.elements()
            .iter()
            .map(|e| match e {
                Field::Str(s) => Ok(s.clone()),
                e => Err(self.wrong(column, e, "a string")),
            })
            .collect()
    }
}

fn integer(f: &Field) -> Option<i64> {
    Some(match *f {
        Field::Byte(v) => v.into(),
        Field::Short(v) => v.into(),
        Field::Int(v) => v.into(),
        Field::Long(v) => v,
        Field::UByte(v) => v.into(),
        Field::UShort(v) => v.into(),
        Field::UInt(v) => v.into(),
        Field::ULong(v) => i64::try_from(v).ok()?,
        _ => return None,
    })
}

fn number(f: &Field) -> Option<f64> {
    match *f {
        Field::Float(v) => Some(v.into()),
        Field::Double(v) => Some(v),
        Field::Float16(v) => Some(v.to_f64()),
        _ => integer(f).map(|v| v as f64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parquet_table::{Column, Table};

    #[test]
    fn reads_back_what_the_table_writer_wrote() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.parquet");
        let mut t = Table::default();
        t.push("i", Column::Int64(vec![3, -4]));
        t.push("f", Column::Float32(vec![0.5, 1.25]));
        t.push(
            "v",
            Column::Float32List {
                width: 2,
                values: vec![1.0, 2.0, 3.0, f32::MIN_POSITIVE],
            },
        );
        t.push("s", Column::Text(vec!["a".into(), "b c".into()]));
        t.push(
            "l",
            Column::TextList(vec![vec!["x".into(), "y".into()], vec![]]),
        );
        t.write(&path).unwrap();
        let rows = read(&path).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].int("i").unwrap(), -4);
        assert_eq!(rows[1].float("f").unwrap(), 1.25);
        assert_eq!(
            rows[1].floats("v").unwrap(),
            [3.0, f64::from(f32::MIN_POSITIVE)]
        );
        assert_eq!(rows[1].text("s").unwrap(), "b c");
        assert_eq!(rows[0].texts("l").unwrap(), ["x", "y"]);
        assert!(rows[1].texts("l").unwrap().is_empty());
        // Wrong type and missing column name the file, row and column.
        let e = rows[0].text("i").unwrap_err().to_string();
        assert!(e.contains("row 0") && e.contains("column i"), "{e}");
        assert!(matches!(
            rows[0].int("nope"),
            Err(RowsError::Missing { .. })
        ));
    }
}
