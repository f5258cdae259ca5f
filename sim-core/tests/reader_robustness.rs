//! Thousands of deterministically mutated RAW files through the reader, the network builder and
//! a short power flow, and mutated DYR files through the DYR reader (strict, then skipping
//! unknown models): every input must end in a value or an error, never a panic. This is the
//! stable-toolchain companion of the cargo-fuzz target in `fuzz/`.

mod common;

use std::panic::{catch_unwind, AssertUnwindSafe};

use sim_core::case::dyr::{read_dyr, DyrOptions};
use sim_core::case::raw::read_raw;
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};

/// SplitMix64: small, deterministic, good enough to drive mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TOKENS: &[&str] = &[
    "0", "-1", "1e309", "nan", "inf", "'", "''", "/", ",", ",,", "Q", "q", "999999", "1000000",
    "-0.0", "1.0.0", "2", "3", "4", "33", "30", "  ", "\t", "\u{e9}", "0 / END",
];

fn mutate(lines: &[&str], rng: &mut Rng) -> String {
    let mut out: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
    for _ in 0..1 + rng.below(4) {
        let n = out.len();
        if n == 0 {
            break;
        }
        let i = rng.below(n);
        match rng.below(9) {
            // Delete a line.
            0 => {
                out.remove(i);
            }
            // Duplicate a line.
            1 => {
                let l = out[i].clone();
                out.insert(i, l);
            }
            // Truncate the file.
            2 => out.truncate(i),
            // Replace a field with a hostile token.
            3 | 4 => {
                let mut fields: Vec<String> = out[i].split(',').map(String::from).collect();
                let f = rng.below(fields.len());
                fields[f] = TOKENS[rng.below(TOKENS.len())].to_string();
                out[i] = fields.join(",");
            }
            // Drop a field (shifts the rest).
            5 => {
                let mut fields: Vec<String> = out[i].split(',').map(String::from).collect();
                if fields.len() > 1 {
                    fields.remove(rng.below(fields.len()));
                }
                out[i] = fields.join(",");
            }
            // Flip a byte to a random ASCII character.
            6 => {
                let mut bytes = out[i].clone().into_bytes();
                if !bytes.is_empty() {
                    let k = rng.below(bytes.len());
                    bytes[k] = 32 + (rng.below(95) as u8);
                }
                out[i] = String::from_utf8_lossy(&bytes).into_owned();
            }
            // Cut a line in the middle.
            7 => {
                let l = &out[i];
                let k = rng.below(l.len() + 1);
                let cut: String = l.chars().take(k).collect();
                out[i] = cut;
            }
            // Swap two lines.
            _ => {
                let j = rng.below(n);
                out.swap(i, j);
            }
        }
    }
    out.join("\n")
}

fn exercise(text: &str) -> (bool, bool) {
    let Ok(case) = read_raw(text, "mutant.raw") else {
        return (false, false);
    };
    let Ok(net) = Network::from_case(&case, &NetworkOptions::default()) else {
        return (true, false);
    };
    if let Ok(mut pf) = PowerFlow::new(
        &net,
        PowerFlowOptions {
            max_iterations: 4,
            enforce_q_limits: true,
            max_q_limit_rounds: 2,
            ..Default::default()
        },
    ) {
        let _ = pf.solve();
    }
    (true, true)
}

fn run(file: &str, n: usize, seed: u64) {
    run_with(file, n, seed, exercise);
}

fn run_with(file: &str, n: usize, seed: u64, exercise: fn(&str) -> (bool, bool)) {
    let text = std::fs::read_to_string(common::data(file)).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut rng = Rng(seed);
    let (mut read_ok, mut built) = (0, 0);
    for k in 0..n {
        let mutant = mutate(&lines, &mut rng);
        match catch_unwind(AssertUnwindSafe(|| exercise(&mutant))) {
            Ok((r, b)) => {
                read_ok += r as usize;
                built += b as usize;
            }
            Err(_) => {
                let path = std::env::temp_dir().join(format!("fidvr-mutant-{seed}-{k}.raw"));
                std::fs::write(&path, &mutant).unwrap();
                panic!(
                    "mutant {k} of {file} panicked; input written to {}",
                    path.display()
                );
            }
        }
    }
    println!("{file}: {n} mutants, {read_ok} passed the first stage, {built} the second");
    // The mutations must exercise both the error paths and the success paths.
    assert!(read_ok > n / 20 && read_ok < n, "{read_ok} of {n} read");
}

#[test]
fn mutated_39_bus_files_never_panic() {
    run(common::IEEE39, 3000, 1);
    run(
        "ieee39/dev_branch/IEEE39bus_v33_multiloads_xfmr4_smallX.raw",
        1000,
        2,
    );
}

#[test]
fn mutated_300_bus_file_never_panics() {
    run(common::IEEE300, 400, 3);
}

fn exercise_dyr(text: &str) -> (bool, bool) {
    let strict = read_dyr(text, "mutant.dyr", DyrOptions::default()).is_ok();
    let lenient = read_dyr(text, "mutant.dyr", DyrOptions { skip_unknown: true }).is_ok();
    (strict, lenient)
}

#[test]
fn mutated_dyr_files_never_panic() {
    run_with("ieee39/IEEE39bus_3AC.dyr", 2000, 4, exercise_dyr);
    run_with("ieee300/IEEE300_dyn_cmld_zone1.dyr", 300, 5, exercise_dyr);
}
