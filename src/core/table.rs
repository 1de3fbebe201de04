//! A message kind declared once: `table!` wraps a message struct and derives, from its fields,
//! the Parquet table it is kept in ([`Row`]: Arrow schema, rows to a batch and back). How each
//! field type becomes columns is written once, in [`crate::core::column::Column`]; the wire
//! JSON Schema comes from the same struct (`schemars`).
//!
//! ```text
//! table! {
//!     #[table(name = "window", version = 2, wall = created_ns)]
//!     /// docs …
//!     #[derive(…)]
//!     pub struct Window {
//!         pub site: String,
//!         [column = ""]            // the points' columns are x, y, z (prefix "")
//!         pub points: [Point; HORIZON],
//!         [added = 2]              // added in v2: a v1 file reads as the default
//!         pub track: u32,
//!         …
//!     }
//! }
//! ```
//! Columns follow the struct's field order; `wall` names the field that decides a row's
//! `date=` partition. Every field is `pub` (a message is plain data).

use arrow_array::RecordBatch;
use arrow_schema::{ArrowError, SchemaRef};

use super::column::ColumnError;

/// A message kind stored as a Parquet table (implemented by `table!`).
pub trait Row: Sized + Send + 'static {
    /// Table (directory) name.
    const TABLE: &'static str;
    /// Version of the table's schema (`schemas/parquet/<table>.v<N>.json`).
    const VERSION: u32;
    fn schema() -> SchemaRef;
    fn to_batch(rows: &[Self]) -> Result<RecordBatch, ArrowError>;
    fn from_batch(batch: &RecordBatch) -> Result<Vec<Self>, ColumnError>;
    /// Host wall-clock time of the row, ns: decides its `date=` partition.
    fn wall_ns(&self) -> i64;
}

macro_rules! table {
    (
        #[table(name = $table:literal, version = $version:literal, wall = $wall:ident)]
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $(
                $(#[$fmeta:meta])*
                $([$($opt:tt)*])?
                pub $field:ident : $fty:ty
            ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis struct $name {
            $( $(#[$fmeta])* pub $field: $fty, )*
        }

        impl $crate::core::table::Row for $name {
            const TABLE: &'static str = $table;
            const VERSION: u32 = $version;

            fn schema() -> ::arrow_schema::SchemaRef {
                let mut fields = Vec::new();
                $(
                    fields.extend(<$fty as $crate::core::column::Column>::fields(
                        $crate::core::table::table!(@column $field $($($opt)*)?),
                    ));
                )*
                ::std::sync::Arc::new(::arrow_schema::Schema::new(fields))
            }

            fn to_batch(
                rows: &[Self],
            ) -> Result<::arrow_array::RecordBatch, ::arrow_schema::ArrowError> {
                let mut columns = Vec::new();
                $(
                    columns.extend(<$fty as $crate::core::column::Column>::arrays(
                        &rows.iter().map(|r| &r.$field).collect::<Vec<_>>(),
                    ));
                )*
                ::arrow_array::RecordBatch::try_new(Self::schema(), columns)
            }

            fn from_batch(
                b: &::arrow_array::RecordBatch,
            ) -> Result<Vec<Self>, $crate::core::column::ColumnError> {
                $(
                    let mut $field = $crate::core::table::table!(
                        @read $fty, b, $field $($($opt)*)?
                    )?
                    .into_iter();
                )*
                let mut rows = Vec::with_capacity(b.num_rows());
                for row in 0..b.num_rows() {
                    rows.push($name {
                        $(
                            $field: $field.next().ok_or_else(|| {
                                $crate::core::column::ColumnError::value(
                                    row,
                                    stringify!($field),
                                    "fewer values than rows",
                                )
                            })?,
                        )*
                    });
                }
                Ok(rows)
            }

            fn wall_ns(&self) -> i64 {
                self.$wall
            }
        }
    };
    (@column $field:ident) => { stringify!($field) };
    (@column $field:ident column = $column:literal) => { $column };
    (@column $field:ident added = $v:literal) => { stringify!($field) };
    (@read $t:ty, $b:ident, $field:ident) => {
        <$t as $crate::core::column::Column>::read($b, stringify!($field))
    };
    (@read $t:ty, $b:ident, $field:ident column = $column:literal) => {
        <$t as $crate::core::column::Column>::read($b, $column)
    };
    (@read $t:ty, $b:ident, $field:ident added = $v:literal) => {
        <$t as $crate::core::column::Column>::read_added($b, stringify!($field))
    };
}
pub(crate) use table;
