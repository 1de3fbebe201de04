//! The journal of a Parquet file being written: an Arrow IPC stream beside it, one record batch
//! per flush, written through to the OS and synced, so a crash loses at most the rows not yet
//! flushed. A Parquet file is unreadable until its footer is written; an IPC stream is readable
//! up to its last complete batch without one (`pyarrow.ipc.open_stream` reads it too).

use std::fs::File;
use std::io::{BufReader, ErrorKind, Write};
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_ipc::reader::StreamReader;
use arrow_ipc::writer::StreamWriter;
use arrow_schema::SchemaRef;

#[derive(Debug, thiserror::Error)]
#[error("journal {path}: {why}")]
pub struct JournalError {
    pub path: PathBuf,
    pub why: String,
}

fn err(path: &Path, e: impl ToString) -> JournalError {
    JournalError {
        path: path.to_path_buf(),
        why: e.to_string(),
    }
}

/// An open journal.
pub struct Journal {
    writer: StreamWriter<File>,
    path: PathBuf,
}

impl Journal {
    /// Creates the journal and makes its header durable.
    pub fn create(path: &Path, schema: &SchemaRef) -> Result<Self, JournalError> {
        let file = File::create(path).map_err(|e| err(path, e))?;
        let mut journal = Self {
            writer: StreamWriter::try_new(file, schema).map_err(|e| err(path, e))?,
            path: path.to_path_buf(),
        };
        journal.sync()?;
        Ok(journal)
    }

    /// Appends one batch and syncs it to disk.
    pub fn append(&mut self, batch: &RecordBatch) -> Result<(), JournalError> {
        self.writer.write(batch).map_err(|e| err(&self.path, e))?;
        self.sync()
    }

    fn sync(&mut self) -> Result<(), JournalError> {
        self.writer.flush().map_err(|e| err(&self.path, e))?;
        let file = self.writer.get_mut();
        file.flush().map_err(|e| err(&self.path, e))?;
        file.sync_data().map_err(|e| err(&self.path, e))
    }

    /// Removes the journal once the Parquet file it stood for is complete.
    pub fn remove(self) -> Result<(), JournalError> {
        drop(self.writer);
        std::fs::remove_file(&self.path).map_err(|e| err(&self.path, e))
    }
}

/// What a journal holds: its schema (`None` when even the header is incomplete) and every
/// complete batch; `torn` when bytes after the last complete batch were cut off.
pub struct Journaled {
    pub schema: Option<SchemaRef>,
    pub batches: Vec<RecordBatch>,
    pub torn: bool,
}

impl Journaled {
    pub fn rows(&self) -> usize {
        self.batches.iter().map(RecordBatch::num_rows).sum()
    }
}

/// Reads a journal up to its last complete batch.
pub fn read(path: &Path) -> Result<Journaled, JournalError> {
    let file = File::open(path).map_err(|e| err(path, e))?;
    let reader = match StreamReader::try_new(BufReader::new(file), None) {
        Ok(r) => r,
        // Killed before the header reached the disk: nothing was journaled.
        Err(_) => {
            return Ok(Journaled {
                schema: None,
                batches: Vec::new(),
                torn: true,
            });
        }
    };
    let schema = Some(reader.schema());
    let mut batches = Vec::new();
    let mut torn = false;
    for batch in reader {
        match batch {
            Ok(b) => batches.push(b),
            Err(arrow_schema::ArrowError::IoError(_, e))
                if e.kind() == ErrorKind::UnexpectedEof =>
            {
                torn = true;
                break;
            }
            Err(e) => {
                // A batch cut inside its body reads as a malformed message: also a torn tail.
                tracing::debug!(journal = %path.display(), error = %e, "journal ends in a torn batch");
                torn = true;
                break;
            }
        }
    }
    Ok(Journaled {
        schema,
        batches,
        torn,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    use arrow_array::Int64Array;
    use arrow_schema::{DataType, Field, Schema};

    fn batch(schema: &SchemaRef, from: i64, n: i64) -> RecordBatch {
        let col = Int64Array::from_iter_values(from..from + n);
        RecordBatch::try_new(schema.clone(), vec![Arc::new(col)]).unwrap()
    }

    #[test]
    fn reads_every_complete_batch_of_a_journal_cut_anywhere() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.arrows");
        let schema: SchemaRef =
            Arc::new(Schema::new(vec![Field::new("v", DataType::Int64, false)]));
        let mut j = Journal::create(&path, &schema).unwrap();
        let mut ends = vec![std::fs::metadata(&path).unwrap().len()];
        for i in 0..3 {
            j.append(&batch(&schema, i * 100, 100)).unwrap();
            ends.push(std::fs::metadata(&path).unwrap().len());
        }
        drop(j);
        let full = std::fs::read(&path).unwrap();
        // Cut the file at every length: the complete batches before the cut are read back.
        for cut in 0..=full.len() {
            std::fs::write(&path, &full[..cut]).unwrap();
            let got = read(&path).unwrap();
            let complete = ends
                .iter()
                .filter(|&&e| e as usize <= cut)
                .count()
                .saturating_sub(1);
            assert_eq!(
                got.batches.len(),
                complete,
                "cut at {cut} of {}",
                full.len()
            );
            assert_eq!(got.rows(), complete * 100);
            if let Some(last) = got.batches.last() {
                let v = last
                    .column(0)
                    .as_any()
                    .downcast_ref::<Int64Array>()
                    .unwrap();
                assert_eq!(v.value(99), complete as i64 * 100 - 1);
            }
        }
    }
}
