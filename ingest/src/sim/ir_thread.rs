//! The IR renderer on a thread of its own, so that the virtual cell's step loop does not wait
//! for its frames: the cell hands over each frame's scene (its poses, and the elements laid
//! since the last frame) and takes the rendered frames back, in order, as they are done.
//!
//! The renderer keeps a copy of the part's elements. Every element but the newest is final
//! (a step may still extend the newest, [`crate::sim::deposition::Deposition`]), so each
//! frame sends only the elements after those already sent as final.

use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use waam_pipeline::vec3::Vec3;

use super::deposition::Bead;
use super::ir::{IrCamera, IrScene, ScenePose};

/// One frame to render, with what the renderer's copy of the elements needs: keep the first
/// `keep`, then append `beads`.
struct Job<T> {
    pose: ScenePose,
    keep: usize,
    beads: Vec<Bead>,
    tag: T,
}

/// Frames handed over and not yet taken back at most (then [`IrRenderThread::submit`]
/// waits: the cell slows down rather than queue without bound).
pub const IN_FLIGHT: usize = 4;

/// The renderer's thread. `T` travels with each frame (its time and sequence number).
#[derive(Debug)]
pub struct IrRenderThread<T: Send + 'static> {
    jobs: Option<SyncSender<Job<T>>>,
    frames: Receiver<(T, Vec<u16>)>,
    in_flight: usize,
    /// How many elements the renderer holds as final, and the first one (a scene whose first
    /// element differs is another part: everything is sent again).
    sent_final: usize,
    first: Option<(Vec3, Vec3, f64)>,
    handle: Option<JoinHandle<()>>,
}

impl<T: Send + 'static> IrRenderThread<T> {
    pub fn start(mut camera: IrCamera) -> std::io::Result<Self> {
        let (jobs, rx) = sync_channel::<Job<T>>(IN_FLIGHT);
        let (tx, frames) = sync_channel(IN_FLIGHT + 1);
        let handle = std::thread::Builder::new().name("ir-render".into()).spawn(move || {
            let mut beads: Vec<Bead> = Vec::new();
            for job in rx {
                beads.truncate(job.keep);
                beads.extend(job.beads);
                let counts = camera.render(&IrScene { pose: job.pose, beads: &beads });
                if tx.send((job.tag, counts)).is_err() {
                    return;
                }
            }
        })?;
        Ok(IrRenderThread {
            jobs: Some(jobs),
            frames,
            in_flight: 0,
            sent_final: 0,
            first: None,
            handle: Some(handle),
        })
    }

    /// Hands over the frame of `pose` over `beads` (the part's elements, all of them), and
    /// puts the frames done by now into `out`. Waits when [`IN_FLIGHT`] are pending.
    pub fn submit(
        &mut self,
        pose: ScenePose,
        beads: &[Bead],
        tag: T,
        out: &mut Vec<(T, Vec<u16>)>,
    ) {
        let first = beads.first().map(|b| (b.start, b.end, b.t_s));
        let keep = if first == self.first { self.sent_final.min(beads.len()) } else { 0 };
        let job = Job { pose, keep, beads: beads[keep..].to_vec(), tag };
        (self.sent_final, self.first) = (beads.len().saturating_sub(1), first);
        while self.in_flight >= IN_FLIGHT && self.wait_one(out) {}
        if self.jobs.as_ref().is_some_and(|j| j.send(job).is_ok()) {
            self.in_flight += 1;
        }
        self.take_done(out);
    }

    /// The frames done by now, in order.
    pub fn take_done(&mut self, out: &mut Vec<(T, Vec<u16>)>) {
        while let Ok(f) = self.frames.try_recv() {
            out.push(f);
            self.in_flight -= 1;
        }
    }

    /// Every frame handed over, once rendered.
    pub fn finish(&mut self, out: &mut Vec<(T, Vec<u16>)>) {
        while self.in_flight > 0 && self.wait_one(out) {}
    }

    /// Waits for the next frame; false when the thread has ended.
    fn wait_one(&mut self, out: &mut Vec<(T, Vec<u16>)>) -> bool {
        match self.frames.recv() {
            Ok(f) => {
                out.push(f);
                self.in_flight -= 1;
                true
            }
            Err(_) => false,
        }
    }
}

impl<T: Send + 'static> Drop for IrRenderThread<T> {
    fn drop(&mut self) {
        // Closing the job channel ends the thread's loop; the frames it still sends are
        // taken (it may be blocked on one) until its end drops the channel.
        self.jobs = None;
        while self.frames.recv().is_ok() {}
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::ir::scenes::{ring_wall, wall_view};
    use waam_schemas::config::CellConfig;

    #[test]
    fn frames_rendered_on_the_thread_are_those_rendered_in_place() {
        // A wall laid element by element, its newest element extended between frames as the
        // deposition does; then another part. Frames from the thread equal, pixel for pixel,
        // those of a camera with the same seed rendering in place.
        let cfg = CellConfig::reference().devices.ir_camera;
        let wall = ring_wall(3, 200.0);
        let mut here = IrCamera::new(&cfg, 9);
        let mut thread = IrRenderThread::start(IrCamera::new(&cfg, 9)).unwrap();
        let (mut expected, mut got) = (Vec::new(), Vec::new());
        let mut frame = 0usize;
        let mut render = |beads: &[Bead], t_s: f64, got: &mut Vec<(usize, Vec<u16>)>| {
            let scene = wall_view(beads, t_s, 4.8, 350.0);
            expected.push(here.render(&scene));
            thread.submit(scene.pose, beads, frame, got);
            frame += 1;
        };
        for n in (1..wall.len()).step_by(37) {
            // The newest element half laid, then whole.
            let mut beads = wall[..n].to_vec();
            let last = beads.len() - 1;
            let whole = beads[last].end;
            beads[last].end = (beads[last].start + whole) / 2.0;
            render(&beads, beads[last].t_s, &mut got);
            beads[last].end = whole;
            render(&beads, beads[last].t_s + 0.05, &mut got);
        }
        let other = ring_wall(2, 90.0);
        render(&other[..other.len() / 2], 60.0, &mut got);
        thread.finish(&mut got);
        assert_eq!(got.len(), expected.len());
        for (k, (tag, counts)) in got.iter().enumerate() {
            assert_eq!(*tag, k, "frames in order");
            assert!(*counts == expected[k], "frame {k} differs");
        }
    }
}
