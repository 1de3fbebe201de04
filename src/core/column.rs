//! Typed columns out of Arrow record batches (Parquet tables, flight logs), with errors that
//! name the column, and the row where a value is wrong; and [`Column`]: how each type a message
//! field has is stored in a Parquet table, written once for every table (`table!`).

use std::sync::Arc;

use arrow_array::builder::{FixedSizeListBuilder, Float64Builder, ListBuilder};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float64Array, Int64Array, ListArray,
    RecordBatch, StringArray, UInt64Array,
};
use arrow_schema::{DataType, Field};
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

/// How a message field's type is stored in a Parquet table: its Arrow fields, its columns, and
/// back. `name` is the field's column name; the point types take it as the prefix of their three
/// per-axis columns (`<name>x`, `<name>y`, `<name>z`).
pub trait Column: Sized {
    /// The Arrow fields the type is stored in.
    fn fields(name: &str) -> Vec<Field>;
    /// The columns of these values, one array for each of [`Column::fields`].
    fn arrays(values: &[&Self]) -> Vec<ArrayRef>;
    /// Every row's value.
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError>;
    /// As [`Column::read`], for a field that a later version of its table added: a file of an
    /// earlier version (without the column) reads as the default.
    fn read_added(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError>
    where
        Self: Default + Clone,
    {
        let first = Self::fields(name).into_iter().next();
        match first {
            Some(f) if batch.column_by_name(f.name()).is_none() => {
                Ok(vec![Self::default(); batch.num_rows()])
            }
            _ => Self::read(batch, name),
        }
    }
}

/// A non-null scalar column: Rust type, Arrow array (built by `$from` from the values), Arrow
/// type and its name in errors, each value written and read.
macro_rules! scalar {
    ($t:ty, $array:ty, $from:expr, $dt:expr, $want:literal, |$v:ident| $write:expr, |$a:ident, $i:ident| $read:expr) => {
        impl Column for $t {
            fn fields(name: &str) -> Vec<Field> {
                vec![Field::new(name, $dt, false)]
            }
            fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
                let array: $array = $from(values.iter().map(|$v| $write));
                vec![Arc::new(array)]
            }
            fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
                let $a = typed::<$array>(batch, name, $want)?;
                Ok((0..batch.num_rows()).map(|$i| $read).collect())
            }
        }
    };
}

fn bools(it: impl Iterator<Item = bool>) -> BooleanArray {
    BooleanArray::from_iter(it.map(Some))
}

#[rustfmt::skip]
mod scalars {
    use super::*;
    scalar!(String, StringArray, StringArray::from_iter_values, DataType::Utf8, "utf8",
        |v| v.as_str(), |a, i| a.value(i).to_string());
    scalar!(i64, Int64Array, Int64Array::from_iter_values, DataType::Int64, "int64",
        |v| **v, |a, i| a.value(i));
    scalar!(u64, UInt64Array, UInt64Array::from_iter_values, DataType::UInt64, "uint64",
        |v| **v, |a, i| a.value(i));
    // A u32 (a track number) is stored as uint64; a value past u32 reads as u32::MAX.
    scalar!(u32, UInt64Array, UInt64Array::from_iter_values, DataType::UInt64, "uint64",
        |v| u64::from(**v), |a, i| u32::try_from(a.value(i)).unwrap_or(u32::MAX));
    scalar!(bool, BooleanArray, bools, DataType::Boolean, "boolean",
        |v| **v, |a, i| a.value(i));
    scalar!(f64, Float64Array, Float64Array::from_iter_values, DataType::Float64, "float64",
        |v| **v, |a, i| a.value(i));
}

/// A nullable number (`null` for `None`).
impl Column for Option<f64> {
    fn fields(name: &str) -> Vec<Field> {
        vec![Field::new(name, DataType::Float64, true)]
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        vec![Arc::new(Float64Array::from_iter(
            values.iter().map(|v| **v),
        ))]
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        let a = typed::<Float64Array>(batch, name, "double")?;
        Ok((0..batch.num_rows())
            .map(|i| (!a.is_null(i)).then(|| a.value(i)))
            .collect())
    }
}

/// A nullable integer (`null` for `None`).
impl Column for Option<i64> {
    fn fields(name: &str) -> Vec<Field> {
        vec![Field::new(name, DataType::Int64, true)]
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        vec![Arc::new(Int64Array::from_iter(values.iter().map(|v| **v)))]
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        let a = typed::<Int64Array>(batch, name, "int64")?;
        Ok((0..batch.num_rows())
            .map(|i| (!a.is_null(i)).then(|| a.value(i)))
            .collect())
    }
}

fn item() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float64, false))
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// N points: three `fixed_size_list<double>[N]` columns, one per axis (oldest/nearest first).
impl<const N: usize> Column for [[f64; 3]; N] {
    fn fields(name: &str) -> Vec<Field> {
        AXES.iter()
            .map(|a| {
                Field::new(
                    format!("{name}{a}"),
                    DataType::FixedSizeList(item(), N as i32),
                    false,
                )
            })
            .collect()
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        (0..3)
            .map(|axis| {
                let mut b =
                    FixedSizeListBuilder::new(Float64Builder::new(), N as i32).with_field(item());
                for pts in values {
                    for p in pts.iter() {
                        b.values().append_value(p[axis]);
                    }
                    b.append(true);
                }
                Arc::new(b.finish()) as ArrayRef
            })
            .collect()
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        let want = format!("fixed_size_list<double>[{N}]");
        let mut cols = Vec::new();
        for a in AXES {
            let column = format!("{name}{a}");
            let list = typed::<FixedSizeListArray>(batch, &column, &want)?;
            let wrong = || ColumnError::Type {
                column: column.clone(),
                want: want.clone(),
            };
            if list.value_length() != N as i32 {
                return Err(wrong());
            }
            let v = list
                .values()
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(wrong)?
                .clone();
            cols.push(v);
        }
        Ok((0..batch.num_rows())
            .map(|i| std::array::from_fn(|k| std::array::from_fn(|a| cols[a].value(i * N + k))))
            .collect())
    }
}

/// A nullable `list<double>` column out of optional number lists.
pub fn list_field(name: &str) -> Field {
    Field::new(name, DataType::List(item()), true)
}

/// Optional number lists as a nullable `list<double>` column.
pub fn flat_list(rows: impl Iterator<Item = Option<Vec<f64>>>) -> ArrayRef {
    let mut b = ListBuilder::new(Float64Builder::new()).with_field(item());
    for r in rows {
        match r {
            Some(v) => {
                b.values().append_slice(&v);
                b.append(true);
            }
            None => b.append(false),
        }
    }
    Arc::new(b.finish())
}

/// A nullable `list<double>` column back to optional number lists.
pub fn read_flat_list(b: &RecordBatch, name: &str) -> Result<Vec<Option<Vec<f64>>>, ColumnError> {
    const WANT: &str = "list<double>";
    let a = typed::<ListArray>(b, name, WANT)?;
    (0..a.len())
        .map(|i| {
            if a.is_null(i) {
                return Ok(None);
            }
            let v = a.value(i);
            let f = v
                .as_any()
                .downcast_ref::<Float64Array>()
                .ok_or_else(|| ColumnError::Type {
                    column: name.to_string(),
                    want: WANT.to_string(),
                })?;
            Ok(Some(f.values().to_vec()))
        })
        .collect()
}

/// Each row's list cut into parts of `M` numbers: `rows` says how many parts a row must have
/// (`None`: any number), `want` how the error names the length it wanted.
pub fn read_parts<const M: usize>(
    b: &RecordBatch,
    name: &str,
    rows: Option<usize>,
) -> Result<Vec<Option<Vec<[f64; M]>>>, ColumnError> {
    read_flat_list(b, name)?
        .into_iter()
        .enumerate()
        .map(|(i, v)| match v {
            None => Ok(None),
            Some(v) if rows.map_or(v.len() % M == 0, |n| v.len() == n * M) => Ok(Some(
                v.chunks(M).map(|c| std::array::from_fn(|j| c[j])).collect(),
            )),
            Some(v) => Err(ColumnError::value(
                i,
                name,
                match rows {
                    Some(n) => format!("{} numbers, not {}", v.len(), n * M),
                    None => format!("{} numbers, not a multiple of {M}", v.len()),
                },
            )),
        })
        .collect()
}

/// N optional numbers: a nullable `list<double>` column of exactly N a row.
impl<const N: usize> Column for Option<[f64; N]> {
    fn fields(name: &str) -> Vec<Field> {
        vec![list_field(name)]
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        vec![flat_list(values.iter().map(|v| v.map(|e| e.to_vec())))]
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        Ok(read_parts::<N>(batch, name, Some(1))?
            .into_iter()
            .map(|v| v.map(|parts| parts[0]))
            .collect())
    }
}

/// N optional points: three nullable `list<double>` columns, one per axis, all set or all null.
impl<const N: usize> Column for Option<[[f64; 3]; N]> {
    fn fields(name: &str) -> Vec<Field> {
        AXES.iter()
            .map(|a| list_field(&format!("{name}{a}")))
            .collect()
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        (0..3)
            .map(|axis| {
                flat_list(
                    values
                        .iter()
                        .map(|r| r.map(|pts| pts.iter().map(|p| p[axis]).collect())),
                )
            })
            .collect()
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        let cols: Vec<Vec<Option<[f64; N]>>> = AXES
            .iter()
            .map(|a| <Option<[f64; N]>>::read(batch, &format!("{name}{a}")))
            .collect::<Result<_, _>>()?;
        (0..batch.num_rows())
            .map(|i| match (cols[0][i], cols[1][i], cols[2][i]) {
                (Some(x), Some(y), Some(z)) => {
                    Ok(Some(std::array::from_fn(|k| [x[k], y[k], z[k]])))
                }
                (None, None, None) => Ok(None),
                _ => Err(ColumnError::value(
                    i,
                    &format!("{name}x"),
                    format!("{name}x, {name}y, {name}z are not all set or all null"),
                )),
            })
            .collect()
    }
}

/// Optional samples, each N points: one nullable `list<double>` column, sample-major
/// (`[s][k][axis]`, 3·N numbers a sample).
impl<const N: usize> Column for Option<Vec<[[f64; 3]; N]>> {
    fn fields(name: &str) -> Vec<Field> {
        vec![list_field(name)]
    }
    fn arrays(values: &[&Self]) -> Vec<ArrayRef> {
        vec![flat_list(values.iter().map(|r| {
            r.as_ref()
                .map(|s| s.iter().flatten().flatten().copied().collect())
        }))]
    }
    fn read(batch: &RecordBatch, name: &str) -> Result<Vec<Self>, ColumnError> {
        let per_sample = 3 * N;
        read_flat_list(batch, name)?
            .into_iter()
            .enumerate()
            .map(|(i, v)| match v {
                None => Ok(None),
                Some(v) if v.len() % per_sample == 0 => Ok(Some(
                    v.chunks(per_sample)
                        .map(|s| std::array::from_fn(|k| std::array::from_fn(|a| s[k * 3 + a])))
                        .collect(),
                )),
                Some(v) => Err(ColumnError::value(
                    i,
                    name,
                    format!("{} numbers, not a multiple of {per_sample}", v.len()),
                )),
            })
            .collect()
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
