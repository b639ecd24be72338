//! Dense slices kept in a file instead of in memory. A print of a tall part plans each layer
//! from its dense slices as it goes, and they are large: a 280 mm cup sliced every 0.1 mm is
//! about a million points, 100 MB as [`Layer`]s. The layers are written exactly (every f64 as
//! its 8 little-endian bytes), so a layer read back plans bit for bit as the one sliced; only
//! each layer's place in the file and its height stay in memory.
//!
//! The caller gives the file: the print uses an unnamed temporary file, which the system
//! removes with the process however it ends, so nothing is left behind.

use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use super::{Layer, Segment};
use crate::error::{Error, Result};
use crate::vec3::Vec3;

#[derive(Debug, Clone, Copy)]
struct Entry {
    offset: u64,
    len: u64,
    height_mm: f64,
    points: usize,
    longest_segment: usize,
}

/// Layers being written, in order.
#[derive(Debug)]
pub struct LayerFileWriter {
    out: BufWriter<File>,
    label: PathBuf,
    index: Vec<Entry>,
    pos: u64,
    buf: Vec<u8>,
}

/// Layers written by a [`LayerFileWriter`], read back one at a time.
#[derive(Debug)]
pub struct LayerFile {
    file: Mutex<File>,
    label: PathBuf,
    index: Vec<Entry>,
}

impl LayerFileWriter {
    /// Writes to `file` from its start; `label` names it in errors.
    pub fn new(file: File, label: impl Into<PathBuf>) -> Self {
        LayerFileWriter {
            out: BufWriter::with_capacity(1 << 16, file),
            label: label.into(),
            index: Vec::new(),
            pos: 0,
            buf: Vec::new(),
        }
    }

    /// Appends the next layer.
    pub fn push(&mut self, layer: &Layer) -> Result<()> {
        self.buf.clear();
        let b = &mut self.buf;
        b.extend_from_slice(&(layer.segments.len() as u64).to_le_bytes());
        for seg in &layer.segments {
            b.push(u8::from(seg.closed));
            b.extend_from_slice(&(seg.len() as u64).to_le_bytes());
            for v in [&seg.points, &seg.normals, &seg.tangents, &seg.increments] {
                debug_assert_eq!(v.len(), seg.len());
                for p in v {
                    for c in [p.x, p.y, p.z] {
                        b.extend_from_slice(&c.to_le_bytes());
                    }
                }
            }
        }
        self.out.write_all(b).map_err(|e| io(&self.label, e))?;
        let len = b.len() as u64;
        self.index.push(Entry {
            offset: self.pos,
            len,
            height_mm: layer.height_mm,
            points: layer.points(),
            longest_segment: layer.segments.iter().map(Segment::len).max().unwrap_or(0),
        });
        self.pos += len;
        Ok(())
    }

    /// The layers written so far.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Done writing: the layers, to read.
    pub fn finish(self) -> Result<LayerFile> {
        let label = self.label;
        let file = self.out.into_inner().map_err(|e| io(&label, e.into_error()))?;
        Ok(LayerFile { file: Mutex::new(file), label, index: self.index })
    }
}

impl LayerFile {
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Every layer's height along the increments (mm), in order.
    pub fn heights_mm(&self) -> Vec<f64> {
        self.index.iter().map(|e| e.height_mm).collect()
    }

    /// The points of layer `i`'s longest segment (0 past the last layer).
    pub fn longest_segment(&self, i: usize) -> usize {
        self.index.get(i).map_or(0, |e| e.longest_segment)
    }

    /// The points of all layers.
    pub fn points(&self) -> usize {
        self.index.iter().map(|e| e.points).sum()
    }

    /// Layer `i`, exactly as it was written.
    pub fn get(&self, i: usize) -> Result<Layer> {
        let e = *self.index.get(i).ok_or_else(|| Error::Config {
            field: "slices".into(),
            message: format!("slice {i} asked for, the slices hold {}", self.index.len()),
        })?;
        let mut bytes = vec![0u8; e.len as usize];
        {
            let mut f = self.file.lock().unwrap_or_else(|p| p.into_inner());
            f.seek(SeekFrom::Start(e.offset)).map_err(|err| io(&self.label, err))?;
            f.read_exact(&mut bytes).map_err(|err| io(&self.label, err))?;
        }
        let corrupt = || Error::Io {
            path: self.label.clone(),
            message: format!("slice {i}: the stored layer is cut short or garbled"),
        };
        let mut r = Bytes(&bytes);
        let n_seg = r.u64().ok_or_else(corrupt)? as usize;
        let mut segments = Vec::with_capacity(n_seg.min(1 << 16));
        for _ in 0..n_seg {
            let closed = r.u8().ok_or_else(corrupt)? != 0;
            let n = r.u64().ok_or_else(corrupt)? as usize;
            if n.saturating_mul(96) > r.0.len() {
                return Err(corrupt());
            }
            let mut vecs = || -> Option<Vec<Vec3>> {
                (0..n).map(|_| Some(Vec3::new(r.f64()?, r.f64()?, r.f64()?))).collect()
            };
            let points = vecs().ok_or_else(corrupt)?;
            let normals = vecs().ok_or_else(corrupt)?;
            let tangents = vecs().ok_or_else(corrupt)?;
            let increments = vecs().ok_or_else(corrupt)?;
            segments.push(Segment { points, normals, tangents, increments, closed });
        }
        if !r.0.is_empty() {
            return Err(corrupt());
        }
        Ok(Layer { segments, height_mm: e.height_mm })
    }

    /// Every layer with its height, but the segments of only layer 0 (where placement looks)
    /// and of `wanted`: what a plan of the slices `wanted` reads, without the rest in memory.
    pub fn sparse(&self, wanted: &[usize]) -> Result<Vec<Layer>> {
        let mut layers: Vec<Layer> = self
            .index
            .iter()
            .map(|e| Layer { segments: Vec::new(), height_mm: e.height_mm })
            .collect();
        for &i in wanted.iter().chain(std::iter::once(&0)) {
            if i < layers.len() && layers[i].segments.is_empty() {
                layers[i] = self.get(i)?;
            }
        }
        Ok(layers)
    }

    /// Each layer in order (read one at a time).
    pub fn iter(&self) -> impl Iterator<Item = Result<Layer>> + '_ {
        (0..self.len()).map(|i| self.get(i))
    }
}

struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.0.split_first_chunk::<N>()?;
        self.0 = rest;
        Some(*head)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|[b]| b)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_le_bytes)
    }
    fn f64(&mut self) -> Option<f64> {
        self.take().map(f64::from_le_bytes)
    }
}

fn io(path: &Path, e: std::io::Error) -> Error {
    Error::Io { path: path.to_path_buf(), message: e.to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parts::Revolution;
    use crate::slice::{SliceConfig, slice_revolution};

    fn spill(layers: &[Layer]) -> LayerFile {
        let file = tempfile::tempfile().unwrap();
        let mut w = LayerFileWriter::new(file, "test slices");
        for l in layers {
            w.push(l).unwrap();
        }
        w.finish().unwrap()
    }

    #[test]
    fn layers_come_back_bit_for_bit_in_any_order() {
        let cfg = SliceConfig { max_layers: 40, base_layers: 2, ..SliceConfig::default() };
        let s = slice_revolution(Revolution::Cup, "cup", &cfg, &mut |_| {}).unwrap();
        let f = spill(&s.layers);
        assert_eq!(f.len(), s.layers.len());
        assert_eq!(f.points(), s.layers.iter().map(Layer::points).sum::<usize>());
        for i in (0..s.layers.len()).rev() {
            // PartialEq on f64 is bit equality for these finite values.
            assert_eq!(f.get(i).unwrap(), s.layers[i], "layer {i}");
        }
        let heights: Vec<f64> = s.layers.iter().map(|l| l.height_mm).collect();
        assert_eq!(f.heights_mm(), heights);
        for (i, l) in s.layers.iter().enumerate() {
            let longest = l.segments.iter().map(|s| s.len()).max().unwrap_or(0);
            assert_eq!(f.longest_segment(i), longest);
        }
        let sparse = f.sparse(&[7, 30]).unwrap();
        assert_eq!(sparse.len(), s.layers.len());
        for (i, l) in sparse.iter().enumerate() {
            assert_eq!(l.height_mm, s.layers[i].height_mm);
            if [0, 7, 30].contains(&i) {
                assert_eq!(l, &s.layers[i]);
            } else {
                assert!(l.segments.is_empty());
            }
        }
        assert!(f.get(s.layers.len()).is_err());
    }

    #[test]
    fn a_garbled_file_is_an_error_naming_it() {
        let cfg = SliceConfig { max_layers: 3, ..SliceConfig::default() };
        let s = slice_revolution(Revolution::Cup, "cup", &cfg, &mut |_| {}).unwrap();
        let f = spill(&s.layers);
        // Cut the file short under the reader.
        f.file.lock().unwrap().set_len(f.index[1].offset + 20).unwrap();
        assert!(f.get(0).is_ok());
        let e = f.get(1).unwrap_err().to_string();
        assert!(e.contains("test slices"), "{e}");
        assert!(f.get(2).is_err());
    }
}
