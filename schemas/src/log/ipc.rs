//! Arrow IPC payloads: a channel's schema is one encapsulated IPC `Schema` message and each
//! MCAP message is one encapsulated IPC `RecordBatch` message (no dictionaries, no IPC body
//! compression). Decoding uses Arrow's own `StreamDecoder`, primed with the schema message,
//! so any plain Arrow IPC reader can read our payloads.

use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use arrow_ipc::reader::StreamDecoder;
use arrow_ipc::writer::{
    CompressionContext, DictionaryTracker, IpcDataGenerator, IpcWriteOptions, write_message,
};
use arrow_schema::{ArrowError, Schema, SchemaRef};

/// The IPC `Schema` message of `schema` (the MCAP schema record's data).
pub fn encode_schema(schema: &Schema) -> Vec<u8> {
    let options = IpcWriteOptions::default();
    let mut tracker = DictionaryTracker::new(false);
    let encoded =
        IpcDataGenerator {}.schema_to_bytes_with_dictionary_tracker(schema, &mut tracker, &options);
    let mut out = Vec::new();
    write_message(&mut out, encoded, &options).expect("writing a schema message to a Vec");
    out
}

/// One batch as an encapsulated IPC `RecordBatch` message (an MCAP message payload).
pub fn encode_batch(batch: &RecordBatch) -> Result<Vec<u8>, ArrowError> {
    let options = IpcWriteOptions::default();
    let mut tracker = DictionaryTracker::new(false);
    let (dictionaries, encoded) = IpcDataGenerator {}.encode(
        batch,
        &mut tracker,
        &options,
        &mut CompressionContext::default(),
    )?;
    if !dictionaries.is_empty() {
        return Err(ArrowError::InvalidArgumentError(
            "waam log payloads carry no dictionaries; use plain string columns".into(),
        ));
    }
    let mut out = Vec::with_capacity(encoded.ipc_message.len() + encoded.arrow_data.len() + 16);
    write_message(&mut out, encoded, &options)?;
    Ok(out)
}

/// The IPC end-of-stream marker (continuation, zero length).
const END_OF_STREAM: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0, 0, 0, 0];

/// Decodes the payloads of one channel.
#[derive(Debug)]
pub struct BatchDecoder {
    schema_message: Buffer,
    schema: SchemaRef,
}

impl BatchDecoder {
    /// From a channel's IPC schema message.
    pub fn new(schema_message: &[u8]) -> Result<Self, ArrowError> {
        // The decoder finishes a message when it sees the next one's prefix: follow the schema
        // with the IPC end-of-stream marker.
        let mut bytes = schema_message.to_vec();
        bytes.extend_from_slice(&END_OF_STREAM);
        let mut decoder = StreamDecoder::new();
        let mut buf = Buffer::from(bytes);
        decoder.decode(&mut buf)?;
        let schema_message = Buffer::from(schema_message.to_vec());
        let schema = decoder.schema().ok_or_else(|| {
            ArrowError::IpcError("schema data holds no IPC Schema message".into())
        })?;
        Ok(BatchDecoder { schema_message, schema })
    }

    /// The channel's Arrow schema.
    pub fn schema(&self) -> &SchemaRef {
        &self.schema
    }

    /// Decodes one message payload into its batch.
    pub fn decode(&self, payload: &[u8]) -> Result<RecordBatch, ArrowError> {
        // A fresh decoder per message keeps messages independent (any one can be read after
        // a seek); priming it with the schema is a few hundred bytes of flatbuffer.
        let mut decoder = StreamDecoder::new();
        let mut bytes = Vec::with_capacity(self.schema_message.len() + payload.len());
        bytes.extend_from_slice(&self.schema_message);
        bytes.extend_from_slice(payload);
        // As for the schema: a batch with an empty body is complete only once the decoder
        // sees what follows it.
        bytes.extend_from_slice(&END_OF_STREAM);
        let mut buf = Buffer::from(bytes);
        let batch = decoder
            .decode(&mut buf)?
            .ok_or_else(|| ArrowError::IpcError("message holds no complete RecordBatch".into()))?;
        if !buf.is_empty() && buf.as_slice() != END_OF_STREAM {
            return Err(ArrowError::IpcError(format!(
                "{} bytes after the RecordBatch message",
                buf.len().saturating_sub(END_OF_STREAM.len())
            )));
        }
        Ok(batch)
    }
}
