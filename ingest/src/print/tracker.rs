//! The live IR tracker on a thread of its own, so that the recorder's loop (feedback,
//! weld cycles, interlocks) does not track frames itself: at 20x the camera's 30 frames/s
//! are 600 frames a second of host time. The loop waits only when [`QUEUE_FRAMES`] frames
//! are queued (the tracker is behind) and at a layer's end.
//!
//! The tracker sees exactly what a replay shows it, in the same order: the run events it
//! uses and the frames, through one queue. Its rows come back in frame order. The end of a
//! layer waits for every frame queued before it, as the next layer's slice depends on them.

use std::sync::mpsc::{Receiver, SyncSender};
use std::thread::JoinHandle;

use waam_pipeline::track::TrackStage;
use waam_schemas::rows::{IrFrame, RunEventKind, TrackFrame, TrackLayer};

use crate::{Error, Result};

/// Frames the tracker may have queued before the recorder waits for it (a bounded queue:
/// 64 frames of 320 x 240 counts are 10 MB).
pub const QUEUE_FRAMES: usize = 64;

#[derive(Debug)]
enum In {
    Event(RunEventKind, i64, Option<i32>),
    Frame(Box<IrFrame>),
    EndLayer { t_ns: i64, layer: u32, slice: usize, previous: Option<usize> },
    Sync,
}

/// What the tracker made of a frame, or of a layer's end.
#[derive(Debug)]
pub enum Tracked {
    /// The frame's row (none before the template exists), and a note stamped with the
    /// frame's time.
    Frame(Option<TrackFrame>, Option<(i64, String)>),
    Layer(Option<TrackLayer>),
    /// Everything queued before a [`LiveTracker::sync`] is done.
    Synced,
}

/// The tracker's thread and its two queues.
#[derive(Debug)]
pub struct LiveTracker {
    tx: Option<SyncSender<In>>,
    rx: Receiver<Tracked>,
    thread: Option<JoinHandle<()>>,
}

fn gone() -> Error {
    Error::Invalid("the live tracker's thread stopped".into())
}

impl LiveTracker {
    pub fn start(mut stage: TrackStage) -> Result<Self> {
        let (tx, inbox) = std::sync::mpsc::sync_channel::<In>(QUEUE_FRAMES);
        let (out, rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("live-tracker".into())
            .spawn(move || {
                for m in inbox {
                    let r = match m {
                        In::Event(kind, t, layer) => {
                            stage.event(kind, t, layer);
                            continue;
                        }
                        In::Frame(f) => {
                            let (row, note) = stage.frame(&f);
                            Tracked::Frame(row, note.map(|n| (f.t_ns, n)))
                        }
                        In::EndLayer { t_ns, layer, slice, previous } => {
                            Tracked::Layer(stage.end_layer(t_ns, layer, slice, previous))
                        }
                        In::Sync => Tracked::Synced,
                    };
                    if out.send(r).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| Error::Invalid(format!("cannot start the live tracker: {e}")))?;
        Ok(LiveTracker { tx: Some(tx), rx, thread: Some(thread) })
    }

    fn send(&self, m: In) -> Result<()> {
        self.tx.as_ref().ok_or_else(gone)?.send(m).map_err(|_| gone())
    }

    /// A run event (only arc on/off and layer starts matter to it), in order with the frames.
    pub fn event(&self, kind: RunEventKind, t_ns: i64, layer: Option<i32>) -> Result<()> {
        self.send(In::Event(kind, t_ns, layer))
    }

    /// A frame to track; waits only while [`QUEUE_FRAMES`] are queued.
    pub fn frame(&self, f: IrFrame) -> Result<()> {
        self.send(In::Frame(Box::new(f)))
    }

    /// The frames tracked since the last call, in order.
    pub fn tracked(&self) -> Vec<Tracked> {
        self.rx.try_iter().collect()
    }

    /// Ends a layer once every frame queued before has been tracked: those frames' results
    /// (first) and the layer's decision.
    pub fn end_layer(
        &self,
        t_ns: i64,
        layer: u32,
        slice: usize,
        previous: Option<usize>,
    ) -> Result<(Vec<Tracked>, Option<TrackLayer>)> {
        match self.ask(In::EndLayer { t_ns, layer, slice, previous })? {
            (before, Tracked::Layer(decision)) => Ok((before, decision)),
            _ => Err(gone()),
        }
    }

    /// Waits until every frame queued so far has been tracked: their results.
    pub fn sync(&self) -> Result<Vec<Tracked>> {
        match self.ask(In::Sync)? {
            (before, Tracked::Synced) => Ok(before),
            _ => Err(gone()),
        }
    }

    /// Sends `m` and waits for its answer (a layer's decision or the sync): the frames'
    /// results before it, and the answer.
    fn ask(&self, m: In) -> Result<(Vec<Tracked>, Tracked)> {
        self.send(m)?;
        let mut before = Vec::new();
        loop {
            match self.rx.recv().map_err(|_| gone())? {
                f @ Tracked::Frame(..) => before.push(f),
                answer => return Ok((before, answer)),
            }
        }
    }
}

impl Drop for LiveTracker {
    fn drop(&mut self) {
        drop(self.tx.take());
        if let Some(h) = self.thread.take() {
            let _ = h.join();
        }
    }
}
