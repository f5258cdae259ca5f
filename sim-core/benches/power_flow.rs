//! Power-flow benchmarks on the IEEE 300-bus base case.
//!
//! - `power_flow/parse`: RAW text to `Case`.
//! - `power_flow/prepare`: network, Y-bus, Jacobian pattern and symbolic LU.
//! - `power_flow/solve` and `solve_q_limits`: the Newton solve alone (prepared once, untimed).
//! - `power_flow/parse_build_solve`: everything from text to a converged solution.
//! - `jacobian_lu/*`: one numeric factorization plus one solve of the 738 x 738 power-flow
//!   Jacobian: fidvr's refactorization on faer's pivots (`refactor`, what every Newton
//!   iteration after the first does), faer's pivoting factorization with fidvr's AMD order
//!   (`faer_pivoting`), SuiteSparse KLU's refactorization (`klu_refactor`, what ANDES uses) and
//!   faer's dense LU, to keep the choice of sparse solver measured.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use faer::linalg::solvers::Solve;
use sim_core::case::raw::read_raw;
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};
use sim_core::sparse_lu::SparseLu;

const RAW: &str = include_str!("../../data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw");

fn power_flow(c: &mut Criterion) {
    let mut g = c.benchmark_group("power_flow");
    g.bench_function("parse", |b| {
        b.iter(|| read_raw(black_box(RAW), "ieee300.raw").unwrap())
    });
    let case = read_raw(RAW, "ieee300.raw").unwrap();
    g.bench_function("prepare", |b| {
        b.iter(|| {
            let net = Network::from_case(black_box(&case), &NetworkOptions::default()).unwrap();
            let pf = PowerFlow::new(&net, PowerFlowOptions::default()).unwrap();
            black_box(pf.n_factorizations());
        })
    });
    let net = Network::from_case(&case, &NetworkOptions::default()).unwrap();
    let mut pf = PowerFlow::new(&net, PowerFlowOptions::default()).unwrap();
    g.bench_function("solve", |b| b.iter(|| assert!(pf.solve().converged)));
    let mut pf_q = PowerFlow::new(
        &net,
        PowerFlowOptions {
            enforce_q_limits: true,
            ..Default::default()
        },
    )
    .unwrap();
    g.bench_function("solve_q_limits", |b| {
        b.iter(|| assert!(pf_q.solve().converged))
    });
    g.bench_function("parse_build_solve", |b| {
        b.iter(|| {
            let case = read_raw(black_box(RAW), "ieee300.raw").unwrap();
            let net = Network::from_case(&case, &NetworkOptions::default()).unwrap();
            let mut pf = PowerFlow::new(&net, PowerFlowOptions::default()).unwrap();
            assert!(pf.solve().converged);
        })
    });
    g.finish();
}

/// SuiteSparse KLU's refactorization with the existing numeric object (what ANDES uses).
#[cfg(feature = "klu-bench")]
fn klu_refactor(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    n: usize,
    col_ptr: &[usize],
    row_idx: &[usize],
    values: &[f64],
    rhs: &[f64],
    x: &mut [f64],
) {
    let columns: Vec<Vec<i32>> = (0..n)
        .map(|c| {
            row_idx[col_ptr[c]..col_ptr[c + 1]]
                .iter()
                .map(|&r| r as i32)
                .collect()
        })
        .collect();
    let spec = klu_rs::KluMatrixSpec::new(&columns, klu_rs::KluSettings::new());
    let mut m = std::rc::Rc::clone(&spec).create_matrix::<f64>().unwrap();
    for (k, v) in values.iter().enumerate() {
        m.data()[k].set(*v);
    }
    assert!(!m.lu_factorize(None), "KLU factorization failed");
    g.bench_function("klu_refactor", |b| {
        b.iter(|| {
            for (k, v) in values.iter().enumerate() {
                m.data()[k].set(*v);
            }
            // An infinite rcond threshold keeps klu-rs from re-running the full factorization.
            m.lu_factorize(Some(f64::INFINITY));
            x.copy_from_slice(rhs);
            m.solve_linear_system(x);
        })
    });
}

fn jacobian_lu(c: &mut Criterion) {
    let case = read_raw(RAW, "ieee300.raw").unwrap();
    let net = Network::from_case(&case, &NetworkOptions::default()).unwrap();
    let mut pf = PowerFlow::new(&net, PowerFlowOptions::default()).unwrap();
    let (col_ptr, row_idx, values) = pf.jacobian_at_start();
    let (col_ptr, row_idx, values) = (col_ptr.to_vec(), row_idx.to_vec(), values.to_vec());
    let n = col_ptr.len() - 1;
    let rhs: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
    let mut g = c.benchmark_group("jacobian_lu");

    let mut lu = SparseLu::<f64>::new(n, &col_ptr, &row_idx).unwrap();
    let mut x = rhs.clone();
    lu.factor(&values).unwrap();
    g.bench_function("refactor", |b| {
        b.iter(|| {
            lu.factor(black_box(&values)).unwrap();
            x.copy_from_slice(&rhs);
            lu.solve_in_place(&mut x);
        })
    });
    assert_eq!(lu.n_pivoting_factorizations(), 1);
    g.bench_function("faer_pivoting", |b| {
        b.iter(|| {
            lu.factor_with_pivoting(black_box(&values)).unwrap();
            x.copy_from_slice(&rhs);
            lu.solve_in_place(&mut x);
        })
    });

    #[cfg(feature = "klu-bench")]
    klu_refactor(&mut g, n, &col_ptr, &row_idx, &values, &rhs, &mut x);
    #[cfg(not(feature = "klu-bench"))]
    eprintln!("klu_refactor skipped: build with --features sim-core/klu-bench to compare with KLU");

    let mut dense = faer::Mat::<f64>::zeros(n, n);
    g.bench_function("faer_dense", |b| {
        b.iter(|| {
            for c in 0..n {
                for p in col_ptr[c]..col_ptr[c + 1] {
                    dense[(row_idx[p], c)] = values[p];
                }
            }
            let lu = dense.partial_piv_lu();
            black_box(lu.solve(faer::ColRef::from_slice(&rhs).as_mat()));
        })
    });
    g.finish();
}

criterion_group!(benches, power_flow, jacobian_lu);
criterion_main!(benches);
