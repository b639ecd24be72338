use waam_pipeline::parts::Part;
use waam_pipeline::slice::*;
fn main() {
    let mesh = Part::Diamond.mesh();
    let li: usize = std::env::args().nth(1).unwrap().parse().unwrap();
    let cfg = SliceConfig { max_layers: li + 1, ..Default::default() };
    let s = slice_mesh(&mesh, "d", &cfg, &mut |_| {}).unwrap();
    let seg = &s.layers[li].segments[0];
    for k in 0..seg.len() {
        let p = seg.points[k];
        if p.x > 25.0 {
            let a = seg.increments[k]; let n = seg.normals[k]; let t = seg.tangents[k];
            println!("{k} p=({:.3},{:.3},{:.4}) t=({:+.3},{:+.3},{:+.3}) n=({:+.3},{:+.3},{:+.3}) a=({:+.3},{:+.3},{:+.3})", p.x,p.y,p.z,t.x,t.y,t.z,n.x,n.y,n.z,a.x,a.y,a.z);
        }
    }
}
