//! The research tracker's own torch template (`tests/data/torch_template.npy`, the template
//! it matched in real FLIR A320 frames) read from NumPy's format, and found by our tracker
//! where it is pasted into frames, within 1 px.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rand::{Rng, SeedableRng, rngs::SmallRng};
use waam_pipeline::npy::read_npy;
use waam_pipeline::track::{TorchTemplate, TrackConfig, Tracker, image_counts};
use waam_schemas::config::CellConfig;
use waam_schemas::rows::IrFrame;

#[test]
fn the_research_torch_template_is_found_where_it_is_pasted_into_frames() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/torch_template.npy");
    let a = read_npy(&std::fs::read(path).unwrap(), "torch_template.npy").unwrap();
    // What the file's README says: 65 x 95 float64.
    assert_eq!(a.shape, vec![65, 95]);
    let (h, w) = (a.shape[0], a.shape[1]);
    // Its values (7 to 93, the research tool's own units) onto 1,500 counts.
    let span = 1500.0;
    let cfg = TrackConfig::default();
    let template = TorchTemplate::from_image(&a.data, w, span, (160.0, 120.0), &cfg, "t.npy")
        .expect("the real template has edges");
    assert_eq!((template.width, template.height), (w, h));
    let torch = image_counts(&a.data, span);
    let cam = CellConfig::reference().devices.ir_camera;
    let (fw, fh) = (cam.width_px as usize, cam.height_px as usize);
    let mut rng = SmallRng::seed_from_u64(3);
    // Anywhere in the frame, edges and corners included, on a noisy background.
    for (k, (u0, v0)) in
        [(20, 30), (113, 71), (225, 175), (0, 0), (57, 160), (180, 12)].into_iter().enumerate()
    {
        let mut counts: Vec<u16> = (0..fw * fh).map(|_| rng.random_range(992..=1008)).collect();
        for y in 0..h {
            for x in 0..w {
                let noise: i32 = rng.random_range(-8..=8);
                counts[(v0 + y) * fw + u0 + x] = (i32::from(torch[y * w + x]) + noise) as u16;
            }
        }
        let frame = IrFrame {
            t_ns: k as i64,
            seq: k as u32,
            width: fw as u16,
            height: fh as u16,
            format: "counts_u16".into(),
            counts,
            ..Default::default()
        };
        let mut tracker = Tracker::new(cfg.clone(), cam.clone(), template.clone());
        let row = tracker.frame(&frame, 0, true);
        assert!(row.torch_found, "pasted at ({u0}, {v0}): not found (ncc {})", row.torch_ncc);
        // The tip is the template's bottom centre.
        let (eu, ev) = (u0 as f64 + w as f64 / 2.0, (v0 + h) as f64);
        let (du, dv) = (row.torch_u_px - eu, row.torch_v_px - ev);
        assert!(
            du.abs() <= 1.0 && dv.abs() <= 1.0,
            "pasted at ({u0}, {v0}): tip found ({:.1}, {:.1}), expected ({eu}, {ev})",
            row.torch_u_px,
            row.torch_v_px
        );
    }
}
