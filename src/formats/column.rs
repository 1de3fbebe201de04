//! Typed columns out of Arrow record batches (Parquet tables, flight logs), with errors that
//! name the column, and the row where a value is wrong.

use arrow_array::{Array, RecordBatch};
use thiserror::Error;

/// A column that is not what its table says.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ColumnError {
    #[error("no column {column:?}")]
    Missing { column: String },
    #[error("column {column:?} is not {want}")]
    Type { column: String, want: String },
    #[error("row {row}: column {column:?}: {why}")]
    Value {
        row: usize,
        column: String,
        why: String,
    },
}

impl ColumnError {
    pub fn value(row: usize, column: &str, why: impl Into<String>) -> Self {
        ColumnError::Value {
            row,
            column: column.to_string(),
            why: why.into(),
        }
    }
}

/// Column `name` as array type `A` (`want` names the Arrow type in the error).
pub fn typed<'b, A: Array + 'static>(
    batch: &'b RecordBatch,
    name: &str,
    want: &str,
) -> Result<&'b A, ColumnError> {
    batch
        .column_by_name(name)
        .ok_or_else(|| ColumnError::Missing {
            column: name.to_string(),
        })?
        .as_any()
        .downcast_ref::<A>()
        .ok_or_else(|| ColumnError::Type {
            column: name.to_string(),
            want: want.to_string(),
        })
}

/// A column added in a later version of a table: `None` in a file of an earlier one.
pub fn optional<'b, A: Array + 'static>(
    batch: &'b RecordBatch,
    name: &str,
    want: &str,
) -> Result<Option<&'b A>, ColumnError> {
    match batch.column_by_name(name) {
        None => Ok(None),
        Some(_) => typed(batch, name, want).map(Some),
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use arrow_array::{Float64Array, Int64Array};
    use arrow_schema::{DataType, Field, Schema};

    use super::*;

    #[test]
    fn a_missing_or_mistyped_column_is_named() {
        let schema = Arc::new(Schema::new(vec![Field::new("t", DataType::Int64, false)]));
        let b = RecordBatch::try_new(schema, vec![Arc::new(Int64Array::from(vec![1, 2]))]).unwrap();
        assert_eq!(typed::<Int64Array>(&b, "t", "int64").unwrap().value(1), 2);
        let e = typed::<Float64Array>(&b, "t", "double").unwrap_err();
        assert_eq!(e.to_string(), r#"column "t" is not double"#);
        let e = typed::<Float64Array>(&b, "x", "double").unwrap_err();
        assert_eq!(e.to_string(), r#"no column "x""#);
        assert!(
            optional::<Float64Array>(&b, "x", "double")
                .unwrap()
                .is_none()
        );
        assert!(optional::<Float64Array>(&b, "t", "double").is_err());
        let e = ColumnError::value(7, "cov", "has 8 numbers");
        assert_eq!(e.to_string(), r#"row 7: column "cov": has 8 numbers"#);
    }
}
