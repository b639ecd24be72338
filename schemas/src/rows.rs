//! Typed rows for every topic of the catalogue and their conversion to and from Arrow
//! `RecordBatch`es.
//!
//! Small, structured rows use `serde_arrow` (the schema is traced from the Rust type, so the
//! two cannot drift apart); rows dominated by big arrays (IR frames, audio, laser profiles)
//! build their Arrow arrays by hand, one copy of the samples, because serde visits every
//! element and those topics carry 95% of a run's bytes. Schemas are pinned by a test
//! (`tests/schemas.rs`): changing one without bumping its version fails the build.

mod controller;
mod plan;
mod run;
mod sensors;
mod stages;
mod truth;
mod weld;

pub use controller::{ControllerJob, ControllerStatus, JointState};
pub use plan::{LayerWaypoint, PartPlacement, ProgramText, SlicePoint, WaypointKind};
pub use run::{ClockSync, RunConfig, RunEvent, RunEventKind, StageVersion};
pub use sensors::{
    AudioChunk, CurrentSample, IrFrame, LaserProfile, MocapBody, MocapFrame, ScanFrame,
};
pub use stages::{MetrologyPoint, MetrologySummary, TrackFrame, TrackLayer};
pub use truth::{TruthBead, TruthDevice, TruthLayer, TruthScan, TruthStickout};
pub use weld::{WeldCommand, WeldState};

use std::sync::Arc;

use arrow_array::types::ArrowPrimitiveType;
use arrow_array::{Array, ArrayRef, ListArray, PrimitiveArray, RecordBatch, StringArray};
use arrow_buffer::{OffsetBuffer, ScalarBuffer};
use arrow_schema::{DataType, Field, FieldRef, SchemaRef};

use crate::topics::Topic;
use crate::{Error, Result};

/// A row of one topic: its catalogue entry, its Arrow schema and the conversions.
pub trait Row: Sized + Send + Sync + Clone + std::fmt::Debug + 'static {
    /// The catalogue entry of the topic this row belongs to.
    const TOPIC: Topic;

    /// The Arrow schema of a batch of these rows (built once).
    fn schema() -> SchemaRef;

    /// Rows to a batch with exactly [`Row::schema`].
    fn to_batch(rows: &[Self]) -> Result<RecordBatch>;

    /// A batch (of this schema) back to rows.
    fn from_batch(batch: &RecordBatch) -> Result<Vec<Self>>;

    /// When the row's sample is valid, ns since the epoch on the host clock.
    fn t_ns(&self) -> i64;
}

/// Options with which every serde_arrow schema of this crate is traced: 32-bit offsets
/// (`List`, `Utf8`) everywhere, so hand-built and traced schemas look alike.
fn tracing_options() -> serde_arrow::schema::TracingOptions {
    serde_arrow::schema::TracingOptions::default()
        .sequence_as_large_list(false)
        .strings_as_large_utf8(false)
}

/// The schema serde_arrow traces for `T`.
pub(crate) fn traced_schema<T: serde::de::DeserializeOwned>(schema_name: &str) -> SchemaRef {
    use serde_arrow::schema::SchemaLike;
    let fields = Vec::<FieldRef>::from_type::<T>(tracing_options())
        .unwrap_or_else(|e| panic!("{schema_name}: the row type must be traceable: {e}"));
    Arc::new(arrow_schema::Schema::new(fields))
}

pub(crate) fn serde_to_batch<T: serde::Serialize>(
    schema: &SchemaRef,
    schema_name: &str,
    rows: &[T],
) -> Result<RecordBatch> {
    serde_arrow::to_record_batch(schema.fields(), &rows).map_err(|e| Error::rows(schema_name, e))
}

pub(crate) fn serde_from_batch<T: serde::de::DeserializeOwned>(
    schema_name: &str,
    batch: &RecordBatch,
) -> Result<Vec<T>> {
    serde_arrow::from_record_batch(batch).map_err(|e| Error::rows(schema_name, e))
}

/// The schema serde_arrow traces from sample rows (for types whose `Deserialize` rejects the
/// placeholder values type tracing feeds it, such as enums stored as strings). Samples must
/// have every `Option` set, so each column gets its real type.
pub(crate) fn sampled_schema<T: serde::Serialize>(schema_name: &str, samples: &[T]) -> SchemaRef {
    use serde_arrow::schema::SchemaLike;
    let fields = Vec::<FieldRef>::from_samples(samples, tracing_options())
        .unwrap_or_else(|e| panic!("{schema_name}: the sample rows must be traceable: {e}"));
    Arc::new(arrow_schema::Schema::new(fields))
}

/// Implements [`Row`] through serde_arrow for a struct with a `t_ns: i64` field; the schema
/// is traced from the type, or from `samples = expr` when given.
macro_rules! serde_row {
    ($ty:ty, $topic:expr, samples = $samples:expr) => {
        $crate::rows::serde_row!(@impl $ty, $topic, $crate::rows::sampled_schema::<$ty>(&Self::TOPIC.schema_name(), &$samples));
    };
    ($ty:ty, $topic:expr) => {
        $crate::rows::serde_row!(@impl $ty, $topic, $crate::rows::traced_schema::<$ty>(&Self::TOPIC.schema_name()));
    };
    (@impl $ty:ty, $topic:expr, $schema:expr) => {
        impl $crate::rows::Row for $ty {
            const TOPIC: $crate::topics::Topic = $topic;

            fn schema() -> arrow_schema::SchemaRef {
                static SCHEMA: std::sync::OnceLock<arrow_schema::SchemaRef> =
                    std::sync::OnceLock::new();
                SCHEMA.get_or_init(|| $schema).clone()
            }

            fn to_batch(rows: &[Self]) -> $crate::Result<arrow_array::RecordBatch> {
                $crate::rows::serde_to_batch(&Self::schema(), Self::TOPIC.schema, rows)
            }

            fn from_batch(batch: &arrow_array::RecordBatch) -> $crate::Result<Vec<Self>> {
                $crate::rows::serde_from_batch(Self::TOPIC.schema, batch)
            }

            fn t_ns(&self) -> i64 {
                self.t_ns
            }
        }
    };
}
pub(crate) use serde_row;

// ---- helpers for the hand-built rows ----

/// The list field type used throughout: `List<item: T not null>`, item named like serde_arrow's.
pub(crate) fn list_of(item: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("element", item, false)))
}

/// A `List<T>` array from one slice per row (one copy of the values).
pub(crate) fn list_array<'a, T, I>(item: DataType, rows: I) -> ListArray
where
    T: ArrowPrimitiveType,
    I: IntoIterator<Item = &'a [T::Native]>,
{
    let mut lengths = Vec::new();
    let mut values: Vec<T::Native> = Vec::new();
    for r in rows {
        lengths.push(r.len());
        values.extend_from_slice(r);
    }
    let values = PrimitiveArray::<T>::new(ScalarBuffer::from(values), None).with_data_type(item);
    ListArray::new(
        Arc::new(Field::new("element", values.data_type().clone(), false)),
        OffsetBuffer::from_lengths(lengths),
        Arc::new(values),
        None,
    )
}

/// Column `name` of `batch` downcast to `A`, with an error that names schema and column.
pub(crate) fn column<'a, A: Array + 'static>(
    batch: &'a RecordBatch,
    schema_name: &str,
    name: &str,
) -> Result<&'a A> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| Error::rows(schema_name, format!("missing column {name}")))?;
    col.as_any().downcast_ref::<A>().ok_or_else(|| {
        Error::rows(schema_name, format!("column {name} has type {}", col.data_type()))
    })
}

/// The values of row `i` of a `List<T>` column.
pub(crate) fn list_values<T: ArrowPrimitiveType>(
    list: &ListArray,
    i: usize,
    schema_name: &str,
) -> Result<Vec<T::Native>> {
    let values = list.value(i);
    let prim = values.as_any().downcast_ref::<PrimitiveArray<T>>().ok_or_else(|| {
        Error::rows(schema_name, format!("list item type is {}", values.data_type()))
    })?;
    Ok(prim.values().to_vec())
}

pub(crate) fn string_column(
    batch: &RecordBatch,
    schema_name: &str,
    name: &str,
) -> Result<Vec<String>> {
    let a: &StringArray = column(batch, schema_name, name)?;
    Ok((0..a.len()).map(|i| a.value(i).to_string()).collect())
}

pub(crate) fn batch(
    schema: SchemaRef,
    columns: Vec<ArrayRef>,
    schema_name: &str,
) -> Result<RecordBatch> {
    RecordBatch::try_new(schema, columns).map_err(|e| Error::rows(schema_name, e))
}
