//! A run's microphone as a WAV file and its IR frames as PNG images, for the tools people
//! listen and look with (`waam export <run> --wav`, `--ir-png`).
//!
//! Both are written whole or not at all: the WAV to `<file>.part` and renamed, the PNG
//! folder as `<folder>.part` and renamed, so an interrupted export leaves no file that looks
//! finished.

use std::path::{Path, PathBuf};

use plotters::style::colors::colormaps::ColorMap;
use plotters::style::colors::colormaps::{Bone, Copper, ViridisRGB};
use serde::Serialize;
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::{AudioChunk, IrFrame};

use waam_pipeline::evaluate::session_of;

use crate::{Error, Result};

fn io(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {e}", path.display()))
}

/// A topic's rows, none where the log has no such topic.
fn rows_if_any<R: waam_schemas::rows::Row>(reader: &LogReader) -> Result<Vec<R>> {
    if reader.channel(R::TOPIC.name).is_err() {
        return Ok(Vec::new());
    }
    Ok(reader.read_rows(TimeRange::ALL)?)
}

/// What `--wav` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct WavReport {
    pub path: PathBuf,
    pub sample_rate_hz: u32,
    /// Samples written, the silence filled into gaps among them.
    pub samples: u64,
    /// Samples of silence where the stream had a gap (its sample counter jumped).
    pub gap_samples: u64,
    /// Samples dropped where the counter went back (a chunk sent twice).
    pub overlap_samples: u64,
    pub seconds: f64,
}

impl std::fmt::Display for WavReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "wrote {} samples ({:.3} s at {} Hz, 32-bit float, mono) to {}",
            self.samples,
            self.seconds,
            self.sample_rate_hz,
            self.path.display()
        )?;
        if self.gap_samples > 0 || self.overlap_samples > 0 {
            write!(
                f,
                "; {} samples of silence in the stream's gaps, {} repeated samples dropped",
                self.gap_samples, self.overlap_samples
            )?;
        }
        Ok(())
    }
}

/// Writes the run's microphone (`/audio/chunk`) as a mono 32-bit float WAV at its recorded
/// rate, each sample where its index in the stream puts it: a gap in the stream (the sample
/// counter jumps) is silence of its length, so the file's time is the recording's.
pub fn write_wav(run: &Path, out: &Path) -> Result<WavReport> {
    let log = session_of(run);
    let reader = LogReader::open(&log)?;
    let chunks: Vec<AudioChunk> = rows_if_any(&reader)?;
    let Some(first) = chunks.first() else {
        return Err(Error::Invalid(format!(
            "{}: no microphone in this run (no /audio/chunk rows)",
            log.display()
        )));
    };
    let rate = first.sample_rate_hz;
    if !(rate.is_finite() && rate >= 1.0 && rate.fract() == 0.0 && rate <= f64::from(u32::MAX)) {
        return Err(Error::Invalid(format!(
            "{}: /audio/chunk sample_rate_hz {rate}: a WAV needs a whole number of Hz",
            log.display()
        )));
    }
    if let Some(c) = chunks.iter().find(|c| c.sample_rate_hz != rate) {
        return Err(Error::Invalid(format!(
            "{}: /audio/chunk sample_rate_hz changes from {rate} to {} at t_ns {}: one WAV \
             holds one rate",
            log.display(),
            c.sample_rate_hz,
            c.t_ns
        )));
    }
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate as u32,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let part = out.with_extension("wav.part");
    let (mut n, mut gaps, mut overlaps) = (0u64, 0u64, 0u64);
    let written = (|| -> std::result::Result<(), hound::Error> {
        let mut w = hound::WavWriter::create(&part, spec)?;
        let start = first.first_sample;
        for c in &chunks {
            // Where this chunk's first sample belongs, against how far the file has got.
            let at = c.first_sample.saturating_sub(start);
            let mut skip = 0usize;
            if at > n {
                for _ in n..at {
                    w.write_sample(0.0f32)?;
                }
                gaps += at - n;
                n = at;
            } else if at < n {
                skip = usize::try_from(n - at).unwrap_or(usize::MAX).min(c.samples.len());
                overlaps += skip as u64;
            }
            for s in &c.samples[skip..] {
                w.write_sample(*s)?;
            }
            n += (c.samples.len() - skip) as u64;
        }
        w.finalize()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&part);
        return Err(io(&part, e));
    }
    std::fs::rename(&part, out).map_err(|e| io(out, e))?;
    Ok(WavReport {
        path: out.to_path_buf(),
        sample_rate_hz: spec.sample_rate,
        samples: n,
        gap_samples: gaps,
        overlap_samples: overlaps,
        seconds: n as f64 / rate,
    })
}

/// How `--ir-png` maps counts to pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Colormap {
    /// 16-bit grayscale, the raw radiometric counts unchanged.
    Raw,
    Viridis,
    Copper,
    Bone,
}

impl Colormap {
    pub fn name(self) -> &'static str {
        match self {
            Colormap::Raw => "raw",
            Colormap::Viridis => "viridis",
            Colormap::Copper => "copper",
            Colormap::Bone => "bone",
        }
    }
}

/// What `--ir-png` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct PngReport {
    pub dir: PathBuf,
    pub frames: usize,
    pub width: u16,
    pub height: u16,
    pub colormap: Colormap,
    /// The counts the colour map spans (the run's least and greatest), or the raw range.
    pub counts_min: u16,
    pub counts_max: u16,
}

impl std::fmt::Display for PngReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let how = match self.colormap {
            Colormap::Raw => "16-bit grayscale, the raw counts".to_string(),
            c => format!(
                "8-bit RGB, {} over counts {}-{} (the run's range)",
                c.name(),
                self.counts_min,
                self.counts_max
            ),
        };
        write!(
            f,
            "wrote {} IR frames ({}x{}, {how}) to {}/ir_<seq>.png",
            self.frames,
            self.width,
            self.height,
            self.dir.display()
        )
    }
}

/// Writes each IR frame of the run as `<dir>/ir_<seq>.png` (six digits): 16-bit grayscale
/// of the raw counts, or with a colour map 8-bit RGB over the run's range of counts (one
/// range for every frame, so that frames compare). `dir` must not exist.
pub fn write_ir_pngs(run: &Path, dir: &Path, colormap: Colormap) -> Result<PngReport> {
    let log = session_of(run);
    if dir.exists() {
        return Err(Error::Invalid(format!(
            "{}: already exists (give a new folder)",
            dir.display()
        )));
    }
    let reader = LogReader::open(&log)?;
    let frames: Vec<IrFrame> = rows_if_any(&reader)?;
    let Some(first) = frames.first() else {
        return Err(Error::Invalid(format!(
            "{}: no IR frames in this run (no /ir/frame rows)",
            log.display()
        )));
    };
    for f in &frames {
        check_ir_frame(&log, f)?;
    }
    let (lo, hi) = frames
        .iter()
        .flat_map(|f| f.counts.iter())
        .fold((u16::MAX, u16::MIN), |(a, b), c| (a.min(*c), b.max(*c)));
    let part = dir.with_extension("part");
    let _ = std::fs::remove_dir_all(&part);
    std::fs::create_dir_all(&part).map_err(|e| io(&part, e))?;
    let written = frames.iter().try_for_each(|f| write_png(&part, f, colormap, lo, hi));
    if let Err(e) = written {
        let _ = std::fs::remove_dir_all(&part);
        return Err(e);
    }
    std::fs::rename(&part, dir).map_err(|e| io(dir, e))?;
    Ok(PngReport {
        dir: dir.to_path_buf(),
        frames: frames.len(),
        width: first.width,
        height: first.height,
        colormap,
        counts_min: if colormap == Colormap::Raw { 0 } else { lo },
        counts_max: if colormap == Colormap::Raw { u16::MAX } else { hi },
    })
}

/// An IR frame's layout, as the exports read it: `counts_u16`, width x height of them. The
/// error names the log and the frame's `seq`.
pub(crate) fn check_ir_frame(log: &Path, f: &IrFrame) -> Result<()> {
    if f.format != "counts_u16" || f.counts.len() != usize::from(f.width) * usize::from(f.height) {
        return Err(Error::Invalid(format!(
            "{}: /ir/frame seq {}: format {:?} with {} counts for {}x{}: expected counts_u16, \
             width x height of them",
            log.display(),
            f.seq,
            f.format,
            f.counts.len(),
            f.width,
            f.height
        )));
    }
    Ok(())
}

/// Counts as 8-bit RGB through `map` over `[lo, hi]` (a colour map, not [`Colormap::Raw`]).
pub(crate) fn rgb8(counts: &[u16], map: Colormap, lo: u16, hi: u16) -> Vec<u8> {
    let (lo, hi) = (f32::from(lo), f32::from(hi).max(f32::from(lo) + 1.0));
    counts
        .iter()
        .flat_map(|c| {
            let v = f32::from(*c);
            let rgb = match map {
                Colormap::Viridis => ViridisRGB.get_color_normalized(v, lo, hi),
                Colormap::Copper => Copper.get_color_normalized(v, lo, hi),
                _ => Bone.get_color_normalized(v, lo, hi),
            };
            [rgb.0, rgb.1, rgb.2]
        })
        .collect()
}

fn write_png(dir: &Path, f: &IrFrame, colormap: Colormap, lo: u16, hi: u16) -> Result<()> {
    let path = dir.join(format!("ir_{:06}.png", f.seq));
    let file = std::fs::File::create(&path).map_err(|e| io(&path, e))?;
    let mut enc =
        png::Encoder::new(std::io::BufWriter::new(file), u32::from(f.width), u32::from(f.height));
    let data: Vec<u8> = match colormap {
        Colormap::Raw => {
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::Sixteen);
            // PNG's samples are big-endian.
            f.counts.iter().flat_map(|c| c.to_be_bytes()).collect()
        }
        map => {
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            rgb8(&f.counts, map, lo, hi)
        }
    };
    let mut w = enc.write_header().map_err(|e| io(&path, e))?;
    w.write_image_data(&data).map_err(|e| io(&path, e))?;
    w.finish().map_err(|e| io(&path, e))
}
