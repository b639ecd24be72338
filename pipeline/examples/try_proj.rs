use waam_pipeline::parts::Part;
use waam_pipeline::slice::*;
use waam_pipeline::slice::project::Projector;
fn main() {
    let mesh = Part::Cup.mesh();
    let cfg = SliceConfig { max_layers: 1, ..Default::default() };
    let s = slice_mesh(&mesh, "cup", &cfg, &mut |_| {}).unwrap();
    let proj = Projector::new(&mesh, 50, 1.0, 10.0);
    let seg = &s.layers[0].segments[0];
    for k in (0..seg.len()).step_by(15) {
        let q = seg.points[k] + seg.increments[k] * 0.1;
        let r = proj.project(q).unwrap();
        let sn = proj.snap(q).unwrap();
        println!("theta {:8.2} q.z {:.6} proj.z {:.6} snap.z {:.6} |a| {:.6} a.z {:.6}", q.y.atan2(q.x).to_degrees(), q.z, r.p.z, sn.p.z, seg.increments[k].norm(), seg.increments[k].z);
    }
}
