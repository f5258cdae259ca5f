//! Every shipped DYR file reads, with the record counts the reference notes give.

mod common;

use std::collections::BTreeMap;

use sim_core::case::dyr::{read_dyr_file, DynModel, DyrOptions};

fn counts(rel: &str) -> BTreeMap<String, usize> {
    let d =
        read_dyr_file(&common::data(rel), DyrOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    assert!(d.warnings.is_empty());
    let mut m = BTreeMap::new();
    for r in &d.records {
        *m.entry(r.model.name().to_string()).or_insert(0) += 1;
    }
    m
}

fn expect(rel: &str, want: &[(&str, usize)]) {
    let got = counts(rel);
    let want: BTreeMap<String, usize> = want.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    assert_eq!(got, want, "{rel}");
}

#[test]
fn ieee300_files() {
    expect(
        "ieee300/IEEE300_dyn_v2.dyr",
        &[("GENROU", 69), ("IEEET1", 63), ("TGOV1", 54)],
    );
    expect(
        "ieee300/IEEE300_dyn_cmld_zone1.dyr",
        &[
            ("GENROU", 69),
            ("IEEET1", 61),
            ("TGOV1", 53),
            ("CMLDBLU2", 47),
        ],
    );
    expect(
        "ieee300/IEEE300_dyn_cmld_allzones.dyr",
        &[
            ("GENROU", 69),
            ("IEEET1", 63),
            ("TGOV1", 54),
            ("CMLDBLU2", 108),
        ],
    );
    expect(
        "ieee300/IEEE300_dyn_v2_cmld_psse.dyr",
        &[
            ("GENROU", 69),
            ("IEEET1", 63),
            ("TGOV1", 54),
            ("CMLDBLU2", 91),
        ],
    );
    expect(
        "ieee300/hadrec/IEEE300_dyn_cmld_zone1.dyr",
        &[
            ("GENROU", 69),
            ("IEEET1", 62),
            ("TGOV1", 53),
            ("CMLDBLU2", 47),
        ],
    );
    expect(
        "ieee300/hadrec/IEEE300_genrou_exdc1_tgov1_zone1ac.dyr",
        &[
            ("GENROU", 69),
            ("EXDC1", 63),
            ("TGOV1", 54),
            ("ACMTBLU1", 34),
        ],
    );
}

#[test]
fn ieee39_files() {
    let base = [
        ("GENROU", 9),
        ("GENCLS", 1),
        ("IEEEG1", 3),
        ("IEESGO", 2),
        ("GAST", 1),
    ];
    let mut all = base.to_vec();
    all.extend([("IEEET1", 9), ("TGOV1", 3)]);
    expect("ieee39/IEEE39bus.dyr", &all);
    let mut ac3 = base.to_vec();
    ac3.extend([("IEEET1", 8), ("TGOV1", 2), ("ACMTBLU1", 3)]);
    expect("ieee39/IEEE39bus_3AC.dyr", &ac3);
    let mut ac4 = base.to_vec();
    ac4.extend([("IEEET1", 8), ("TGOV1", 2), ("ACMTBLU1", 4)]);
    expect("ieee39/IEEE39bus_4motorw_4AC.dyr", &ac4);
    expect(
        "ieee39/hadrec/IEEE39_rllib/IEEE39bus_3AC_gridpack.dyr",
        &[("GENSAL", 9), ("ESST1A", 9), ("GENCLS", 1), ("ACMTBLU1", 3)],
    );
    expect(
        "ieee39/hadrec/IEEE39/IEEE39bus_3AC_exdc1_gridpack.dyr",
        &[
            ("GENSAL", 11),
            ("EXDC1", 9),
            ("WSIEG1", 9),
            ("GENCLS", 1),
            ("ACMTBLU1", 3),
        ],
    );
}

#[test]
fn composite_load_blocks_match_the_reference_notes() {
    let d = read_dyr_file(
        &common::data("ieee300/IEEE300_dyn_cmld_zone1.dyr"),
        DyrOptions::default(),
    )
    .unwrap();
    let DynModel::Cmldblu2(c) = &d
        .records
        .iter()
        .find(|r| r.model.name() == "CMLDBLU2")
        .unwrap()
        .model
    else {
        unreachable!()
    };
    // Reference notes, section 4.2.
    assert_eq!(c.head("MVA"), Some(-1.25));
    assert_eq!(c.head("Xxf"), Some(0.08));
    assert_eq!(c.head("FmD"), Some(0.444));
    assert_eq!(c.head("Fel"), Some(0.088));
    let m = c.motor_d();
    assert_eq!(
        (m.tstall, m.trst, m.comp_lf, m.comp_pf, m.vstall),
        (0.032, 0.3, 1.0, 0.98, 0.45)
    );
    assert_eq!(
        (m.rstall, m.xstall, m.frst, m.vrst, m.fuvr, m.uvtr1, m.ttr2),
        (0.1, 0.1, 0.2, 0.95, 0.1, 0.6, 9999.0)
    );
    assert_eq!(c.frcel(), 1.0);
}
