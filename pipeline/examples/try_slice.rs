use waam_pipeline::parts::Part;
use waam_pipeline::slice::*;
fn main() {
    let name = std::env::args().nth(1).unwrap_or("cup".into());
    let part = Part::from_name(&name).unwrap();
    let mesh = part.mesh();
    let cfg = SliceConfig::default();
    let t = std::time::Instant::now();
    let s = slice_mesh(&mesh, &name, &cfg, &mut |_| {}).unwrap();
    let el = t.elapsed();
    let sum = SliceSummary::of(&s);
    println!("{:?} in {:?}", sum, el);
    let li: usize = std::env::var("L").map(|v| v.parse().unwrap()).unwrap_or(s.layers.len()*9/10); let l = &s.layers[li];
    let seg = &l.segments[0];
    let zm: f64 = seg.points.iter().map(|p| p.z).sum::<f64>() / seg.len() as f64;
    for k in (0..seg.len()).step_by(std::env::var("STEP").map(|v| v.parse().unwrap()).unwrap_or(seg.len()/24)) {
        let p = seg.points[k]; let a = seg.increments[k]; let n = seg.normals[k];
        println!("theta {:7.2} t=({:+.4},{:+.4},{:+.4}) dz {:+.4} a=({:+.4},{:+.4},{:+.4}) n=({:+.4},{:+.4},{:+.4}) radial_a {:+.5}", p.y.atan2(p.x).to_degrees(), seg.tangents[k].x, seg.tangents[k].y, seg.tangents[k].z, p.z - zm, a.x,a.y,a.z, n.x,n.y,n.z,
          (a.x*p.y - a.y*p.x)/p.x.hypot(p.y));
    }
    for (i, l) in s.layers.iter().enumerate().step_by(s.layers.len() / 10 + 1) {
        println!("layer {i}: segs {} pts {} z {:.3}..{:.3}", l.segments.len(), l.points(),
            l.segments.iter().flat_map(|s| s.points.iter().map(|p| p.z)).fold(f64::INFINITY, f64::min),
            l.segments.iter().flat_map(|s| s.points.iter().map(|p| p.z)).fold(f64::NEG_INFINITY, f64::max));
    }
}
#[allow(dead_code)]
fn dummy() {}
