//! Other projects' dataset formats. `lerobot` exports taco's derived datasets as LeRobotDataset
//! v3 directories and imports such directories as taco raw episodes (both checked against
//! LeRobot's own reader in `tests/lerobot.rs`); `parquet_table` writes and `parquet_rows` reads
//! the parquet files those formats are made of. Pure file work: no bus, no runtime.

pub mod lerobot;
pub mod parquet_rows;
pub mod parquet_table;
