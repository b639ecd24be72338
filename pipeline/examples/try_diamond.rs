use waam_pipeline::parts::Part;
use waam_pipeline::slice::*;
fn main() {
    let mesh = Part::Diamond.mesh();
    let cfg = SliceConfig { max_layers: 400, smooth: std::env::var("SM").map(|v| v.parse().unwrap()).unwrap_or(5), neighbours: std::env::var("NB").map(|v| v.parse().unwrap()).unwrap_or(50), ..Default::default() };
    let s = slice_mesh(&mesh, "d", &cfg, &mut |_| {}).unwrap();
    let mut last = 0;
    for (i, l) in s.layers.iter().enumerate() {
        if l.segments.len() != last || i % 50 == 0 {
            last = l.segments.len();
            let zs: Vec<f64> = l.segments.iter().flat_map(|s| s.points.iter().map(|p| p.z)).collect();
            println!("layer {i}: segs {} closed {:?} pts {:?} z {:.3}..{:.3}", l.segments.len(), l.segments.iter().map(|s| s.closed).collect::<Vec<_>>(), l.segments.iter().map(|s| s.len()).collect::<Vec<_>>(),
                zs.iter().cloned().fold(f64::INFINITY, f64::min), zs.iter().cloned().fold(f64::NEG_INFINITY, f64::max));
            for seg in &l.segments { let a = seg.points[0]; let b = seg.points[seg.len()-1]; println!("   {:.2},{:.2},{:.2} -> {:.2},{:.2},{:.2}", a.x,a.y,a.z,b.x,b.y,b.z); }
        }
    }
}
