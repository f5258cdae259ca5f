use num_complex::Complex64 as C64;
use sim_core::case::raw::read_raw_file;
use sim_core::network::{Network, NetworkOptions, YBus};
use sim_core::sparse_lu::SparseLu;
fn main() {
    let base = read_raw_file(std::path::Path::new(
        "data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw",
    ))
    .unwrap();
    let net = Network::from_case(&base, &NetworkOptions::default()).unwrap();
    let y = YBus::new(&net);
    let mut vals = y.values().to_vec();
    for g in &net.gens {
        vals[y.diag_pos()[g.bus]] += C64::new(0.1, -8.0);
    }
    for l in &net.loads {
        vals[y.diag_pos()[l.bus]] += l.s_pu.conj();
    }
    let n = y.n();
    let mut lu = SparseLu::<C64>::new(n, y.col_ptr(), y.row_idx()).unwrap();
    lu.factor(&vals).unwrap();
    println!("n {n} nnz(Y) {} nnz(L,U) {:?}", y.nnz(), lu.factor_nnz());
    let mut x = vec![C64::new(1.0, 0.0); n];
    let t = std::time::Instant::now();
    for _ in 0..10000 {
        lu.solve_in_place(&mut x);
    }
    println!("solve {:?}", t.elapsed() / 10000);
}
