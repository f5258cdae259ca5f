//! Training configs out of range are refused by `TrainConfig::validate` naming the field, never
//! accepted to panic or train on NaN later: every float of the config and its sub-configs,
//! NaN, infinities and out-of-range values alike.

use es_core::train::TrainConfig;

const BASE: &str = r#"
method = "guided-meta-es"
iterations = 4
scenarios_per_direction = 1
[optimizer]
directions = 4
top_directions = 2
subspace = 2
[mso]
latent_dim = 2
evaluations = 6
"#;

/// `BASE` with `line` appended to its `[section]` (a TOML table may be reopened only once, so
/// the line goes in where the section starts).
fn with(section: &str, line: &str) -> String {
    let header = format!("[{section}]\n");
    let at = BASE.find(&header).expect("section") + header.len();
    format!("{}{line}\n{}", &BASE[..at], &BASE[at..])
}

#[test]
fn the_base_config_validates() {
    TrainConfig::from_toml(BASE).unwrap();
    TrainConfig::from_toml(&with("mso", "sigma = 1e-3\nbounds = [-2.0, 0.5]")).unwrap();
}

#[test]
fn every_float_out_of_range_is_refused_by_field() {
    let cases = [
        ("mso", "sigma = 0.0", "mso.sigma"),
        ("mso", "sigma = -0.3", "mso.sigma"),
        ("mso", "sigma = nan", "mso.sigma"),
        ("mso", "sigma = inf", "mso.sigma"),
        ("mso", "bounds = [1.0, -1.0]", "mso.bounds"),
        ("mso", "bounds = [1.0, 1.0]", "mso.bounds"),
        ("mso", "bounds = [nan, 1.0]", "mso.bounds"),
        ("mso", "bounds = [-1.0, nan]", "mso.bounds"),
        ("mso", "bounds = [-inf, 1.0]", "mso.bounds"),
        ("mso", "bounds = [-1.0, inf]", "mso.bounds"),
        ("optimizer", "sigma = nan", "optimizer.sigma"),
        ("optimizer", "sigma = 0.0", "optimizer.sigma"),
        ("optimizer", "sigma = inf", "optimizer.sigma"),
        ("optimizer", "step_size = nan", "optimizer.step_size"),
        ("optimizer", "step_size = -1.0", "optimizer.step_size"),
        ("optimizer", "step_size = inf", "optimizer.step_size"),
        ("optimizer", "alpha = nan", "optimizer.alpha"),
        ("optimizer", "alpha = 1.5", "optimizer.alpha"),
        ("optimizer", "alpha = -0.1", "optimizer.alpha"),
        ("optimizer", "beta = nan", "optimizer.beta"),
        ("optimizer", "beta = 0.0", "optimizer.beta"),
        ("optimizer", "beta = inf", "optimizer.beta"),
        ("optimizer", "decay = nan", "optimizer.decay"),
        ("optimizer", "decay = 0.0", "optimizer.decay"),
        ("optimizer", "decay = 1.5", "optimizer.decay"),
        ("optimizer", "decay = inf", "optimizer.decay"),
    ];
    for (section, line, field) in cases {
        let text = with(section, line);
        let e = TrainConfig::from_toml(&text).expect_err(line);
        assert_eq!(e.field, field, "{section}: {line}: {e}");
        assert!(e.to_string().contains(field), "{e}");
    }
}

#[test]
fn bad_mso_floats_are_refused_for_every_method() {
    // The non-meta methods never search a latent, but a config that says sigma = 0 is wrong
    // whatever reads it.
    for method in ["ars", "guided-es", "guided-meta-es-tam"] {
        let text = with("mso", "bounds = [1.0, -1.0]")
            .replace("\"guided-meta-es\"", &format!("\"{method}\""));
        let e = TrainConfig::from_toml(&text).expect_err(method);
        assert_eq!(e.field, "mso.bounds", "{method}: {e}");
    }
}
