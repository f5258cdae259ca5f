//! Reader for PSS/E DYR dynamic data files.
//!
//! A record is `BUS 'MODEL' ID CON ... /`, free-format over as many lines as it needs and ended
//! by `/`; user models are `BUS 'USRLOD' ID 'NAME' IT IM NI NC NS NV NX ICON(1..NI) CON(1..NC) /`.
//! Lines whose first non-blank characters are `//` or `#` are comments (the RLGC files comment
//! records out and annotate sections that way). Parameters are kept in PSS/E order with their PSS/E names; the models that use
//! them live in the dynamic simulator. An unknown model name is an error that names it, unless
//! the caller asks to skip unknown models, which then gives one warning per skipped record.

use serde::Serialize;

use super::tokens::{parse_float, parse_int, split_fields};
use crate::error::{CaseError, Location};

/// Declares a parameter struct with one `f64` per PSS/E CON, in order.
macro_rules! cons {
    ($(#[$m:meta])* $name:ident = $model:literal { $($(#[$fm:meta])* $field:ident = $pss:literal),* $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, PartialEq, Serialize)]
        pub struct $name {
            $($(#[$fm])* pub $field: f64,)*
        }
        impl $name {
            /// The PSS/E model name.
            pub const MODEL: &'static str = $model;
            /// PSS/E names of the CONs, in order.
            pub const NAMES: &'static [&'static str] = &[$($pss),*];
            fn from_cons(v: &[f64]) -> Self {
                let mut it = v.iter().copied();
                $name { $($field: it.next().expect("length checked by the caller"),)* }
            }
        }
    };
}

cons! {
    /// GENROU: round-rotor generator, sub-transient model, quadratic saturation.
    Genrou = "GENROU" {
        /// T'do, s.
        tdo_p = "T'do", /// T''do, s.
        tdo_pp = "T''do", /// T'qo, s.
        tqo_p = "T'qo", /// T''qo, s.
        tqo_pp = "T''qo", /// Inertia H, s on MBASE.
        h = "H", /// Speed damping D, pu.
        d = "D", /// Xd.
        xd = "Xd", /// Xq.
        xq = "Xq", /// X'd.
        xd_p = "X'd", /// X'q.
        xq_p = "X'q", /// X''d (= X''q).
        xd_pp = "X''d", /// Xl.
        xl = "Xl", /// S(1.0).
        s10 = "S(1.0)", /// S(1.2).
        s12 = "S(1.2)",
    }
}

cons! {
    /// GENSAL: salient-pole generator, sub-transient model, quadratic saturation on the d axis.
    Gensal = "GENSAL" {
        /// T'do, s.
        tdo_p = "T'do", /// T''do, s.
        tdo_pp = "T''do", /// T''qo, s.
        tqo_pp = "T''qo", /// H, s.
        h = "H", /// D, pu.
        d = "D", /// Xd.
        xd = "Xd", /// Xq.
        xq = "Xq", /// X'd.
        xd_p = "X'd", /// X''d (= X''q).
        xd_pp = "X''d", /// Xl.
        xl = "Xl", /// S(1.0).
        s10 = "S(1.0)", /// S(1.2).
        s12 = "S(1.2)",
    }
}

cons! {
    /// GENCLS: classical generator (constant voltage behind the source reactance).
    Gencls = "GENCLS" {
        /// H, s.
        h = "H", /// D, pu.
        d = "D",
    }
}

cons! {
    /// IEEET1: IEEE type 1 excitation system.
    Ieeet1 = "IEEET1" {
        /// TR, s.
        tr = "TR", /// KA.
        ka = "KA", /// TA, s.
        ta = "TA", /// VRMAX.
        vrmax = "VRMAX", /// VRMIN.
        vrmin = "VRMIN", /// KE.
        ke = "KE", /// TE, s.
        te = "TE", /// KF.
        kf = "KF", /// TF, s.
        tf = "TF", /// Switch (unused by PSS/E's model).
        switch = "SWITCH", /// E1.
        e1 = "E1", /// SE(E1).
        se1 = "SE(E1)", /// E2.
        e2 = "E2", /// SE(E2).
        se2 = "SE(E2)",
    }
}

cons! {
    /// EXST1: IEEE type ST1 excitation system.
    Exst1 = "EXST1" {
        /// TR, s.
        tr = "TR", /// VIMAX.
        vimax = "VIMAX", /// VIMIN.
        vimin = "VIMIN", /// TC, s.
        tc = "TC", /// TB, s.
        tb = "TB", /// KA.
        ka = "KA", /// TA, s.
        ta = "TA", /// VRMAX.
        vrmax = "VRMAX", /// VRMIN.
        vrmin = "VRMIN", /// KC.
        kc = "KC", /// KF.
        kf = "KF", /// TF, s.
        tf = "TF",
    }
}

cons! {
    /// ESST1A: IEEE ST1A excitation system (ICONs UEL and VOS are kept in the record).
    Esst1a = "ESST1A" {
        /// TR, s.
        tr = "TR", /// VIMAX.
        vimax = "VIMAX", /// VIMIN.
        vimin = "VIMIN", /// TC, s.
        tc = "TC", /// TB, s.
        tb = "TB", /// TC1, s.
        tc1 = "TC1", /// TB1, s.
        tb1 = "TB1", /// KA.
        ka = "KA", /// TA, s.
        ta = "TA", /// VAMAX.
        vamax = "VAMAX", /// VAMIN.
        vamin = "VAMIN", /// VRMAX.
        vrmax = "VRMAX", /// VRMIN.
        vrmin = "VRMIN", /// KC.
        kc = "KC", /// KF.
        kf = "KF", /// TF, s.
        tf = "TF", /// KLR.
        klr = "KLR", /// ILR.
        ilr = "ILR",
    }
}

cons! {
    /// SEXS: simplified excitation system.
    Sexs = "SEXS" {
        /// TA/TB.
        ta_over_tb = "TA/TB", /// TB, s.
        tb = "TB", /// K.
        k = "K", /// TE, s.
        te = "TE", /// EMIN.
        emin = "EMIN", /// EMAX.
        emax = "EMAX",
    }
}

cons! {
    /// EXDC1: IEEE type DC1 excitation system.
    Exdc1 = "EXDC1" {
        /// TR, s.
        tr = "TR", /// KA.
        ka = "KA", /// TA, s.
        ta = "TA", /// TB, s.
        tb = "TB", /// TC, s.
        tc = "TC", /// VRMAX.
        vrmax = "VRMAX", /// VRMIN.
        vrmin = "VRMIN", /// KE.
        ke = "KE", /// TE, s.
        te = "TE", /// KF.
        kf = "KF", /// TF1, s.
        tf1 = "TF1", /// Switch.
        switch = "SWITCH", /// E1.
        e1 = "E1", /// SE(E1).
        se1 = "SE(E1)", /// E2.
        e2 = "E2", /// SE(E2).
        se2 = "SE(E2)",
    }
}

cons! {
    /// TGOV1: steam turbine-governor.
    Tgov1 = "TGOV1" {
        /// R, pu droop on MBASE.
        r = "R", /// T1, s.
        t1 = "T1", /// VMAX, pu.
        vmax = "VMAX", /// VMIN, pu.
        vmin = "VMIN", /// T2, s.
        t2 = "T2", /// T3, s.
        t3 = "T3", /// Dt, pu.
        dt = "Dt",
    }
}

cons! {
    /// IEEEG1: IEEE type 1 speed-governing model (ICONs IBUS2 and IMACH2 kept in the record).
    Ieeeg1 = "IEEEG1" {
        /// K.
        k = "K", /// T1, s.
        t1 = "T1", /// T2, s.
        t2 = "T2", /// T3, s.
        t3 = "T3", /// Uo, pu/s.
        uo = "Uo", /// Uc, pu/s.
        uc = "Uc", /// PMAX.
        pmax = "PMAX", /// PMIN.
        pmin = "PMIN", /// T4, s.
        t4 = "T4", /// K1.
        k1 = "K1", /// K2.
        k2 = "K2", /// T5, s.
        t5 = "T5", /// K3.
        k3 = "K3", /// K4.
        k4 = "K4", /// T6, s.
        t6 = "T6", /// K5.
        k5 = "K5", /// K6.
        k6 = "K6", /// T7, s.
        t7 = "T7", /// K7.
        k7 = "K7", /// K8.
        k8 = "K8",
    }
}

cons! {
    /// IEESGO: IEEE standard governor.
    Ieesgo = "IEESGO" {
        /// T1, s.
        t1 = "T1", /// T2, s.
        t2 = "T2", /// T3, s.
        t3 = "T3", /// T4, s.
        t4 = "T4", /// T5, s.
        t5 = "T5", /// T6, s.
        t6 = "T6", /// K1.
        k1 = "K1", /// K2.
        k2 = "K2", /// K3.
        k3 = "K3", /// PMAX.
        pmax = "PMAX", /// PMIN.
        pmin = "PMIN",
    }
}

cons! {
    /// GAST: gas turbine-governor.
    Gast = "GAST" {
        /// R.
        r = "R", /// T1, s.
        t1 = "T1", /// T2, s.
        t2 = "T2", /// T3, s.
        t3 = "T3", /// AT, load limit.
        at = "AT", /// KT.
        kt = "KT", /// VMAX.
        vmax = "VMAX", /// VMIN.
        vmin = "VMIN", /// DTURB.
        dturb = "DTURB",
    }
}

cons! {
    /// The single-phase A/C motor ("motor D", performance model): the 35 CONs of ACMTBLU1 and
    /// the motor-D block of CMLDBLU2, in their common order.
    AcMotor = "ACMTBLU1" {
        /// Tstall, s.
        tstall = "Tstall", /// Trestart, s.
        trst = "Trst", /// Tv, voltage filter, s.
        tv = "Tv", /// Tf, frequency filter, s.
        tf = "Tf", /// CompLF (LFmD in CMLDBLU2).
        comp_lf = "CompLF", /// CompPF.
        comp_pf = "CompPF", /// Vstall, pu.
        vstall = "Vstall", /// Rstall, pu on the motor base.
        rstall = "Rstall", /// Xstall, pu on the motor base.
        xstall = "Xstall", /// LFadj.
        lfadj = "LFadj", /// Kp1.
        kp1 = "Kp1", /// Np1.
        np1 = "Np1", /// Kq1.
        kq1 = "Kq1", /// Nq1.
        nq1 = "Nq1", /// Kp2.
        kp2 = "Kp2", /// Np2.
        np2 = "Np2", /// Kq2.
        kq2 = "Kq2", /// Nq2.
        nq2 = "Nq2", /// Vbrk, pu.
        vbrk = "Vbrk", /// Frst: fraction that can restart.
        frst = "Frst", /// Vrst, pu.
        vrst = "Vrst", /// CmpKpf.
        cmp_kpf = "CmpKpf", /// CmpKqf.
        cmp_kqf = "CmpKqf", /// Vc1off, pu.
        vc1off = "Vc1off", /// Vc2off, pu.
        vc2off = "Vc2off", /// Vc1on, pu.
        vc1on = "Vc1on", /// Vc2on, pu.
        vc2on = "Vc2on", /// Tth, thermal time constant, s.
        tth = "Tth", /// Th1t.
        th1t = "Th1t", /// Th2t.
        th2t = "Th2t", /// Fuvr: fraction with under-voltage relay.
        fuvr = "Fuvr", /// UVtr1, pu.
        uvtr1 = "UVtr1", /// Ttr1, s.
        ttr1 = "Ttr1", /// UVtr2, pu.
        uvtr2 = "UVtr2", /// Ttr2, s.
        ttr2 = "Ttr2",
    }
}

/// The WECC composite load CMLDBLU2: all 133 CONs in PSS/E order, with named access to the
/// parts fidvr uses.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cmld {
    /// The 133 CONs.
    pub cons: Vec<f64>,
    /// The ICONs of the record.
    pub icons: Vec<i64>,
}

impl Cmld {
    /// Number of CONs of CMLDBLU2.
    pub const N_CONS: usize = 133;
    /// Index of the first motor-D CON (Tstall).
    pub const MOTOR_D: usize = 97;
    /// Names of the feeder, fraction and static-load CONs (indices 0 to 36).
    pub const HEAD_NAMES: [&'static str; 37] = [
        "MVA", "Bss", "Rfdr", "Xfdr", "Fb", "Xxf", "TfixHS", "TfixLS", "LTC", "Tmin", "Tmax",
        "step", "Vmin", "Vmax", "Tdel", "Ttap", "Rcomp", "Xcomp", "FmA", "FmB", "FmC", "FmD",
        "Fel", "PFel", "Vd1", "Vd2", "PFs", "P1e", "P1c", "P2e", "P2c", "Pfrq", "Q1e", "Q1c",
        "Q2e", "Q2c", "Qfrq",
    ];

    /// A CON by its name among [`Cmld::HEAD_NAMES`].
    pub fn head(&self, name: &str) -> Option<f64> {
        Cmld::HEAD_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|k| self.cons[k])
    }

    /// The motor-D block.
    pub fn motor_d(&self) -> AcMotor {
        AcMotor::from_cons(&self.cons[Cmld::MOTOR_D..Cmld::MOTOR_D + AcMotor::NAMES.len()])
    }

    /// Frcel, the last CON.
    pub fn frcel(&self) -> f64 {
        self.cons[Cmld::N_CONS - 1]
    }
}

/// A dynamic model with its parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[non_exhaustive]
pub enum DynModel {
    /// GENROU.
    Genrou(Genrou),
    /// GENSAL.
    Gensal(Gensal),
    /// GENCLS.
    Gencls(Gencls),
    /// IEEET1.
    Ieeet1(Ieeet1),
    /// EXST1.
    Exst1(Exst1),
    /// ESST1A with its ICONs (UEL, VOS).
    Esst1a(Esst1a, [i64; 2]),
    /// SEXS.
    Sexs(Sexs),
    /// EXDC1.
    Exdc1(Exdc1),
    /// TGOV1.
    Tgov1(Tgov1),
    /// IEEEG1 with its ICONs (IBUS2, IMACH2).
    Ieeeg1(Ieeeg1, [i64; 2]),
    /// IEESGO.
    Ieesgo(Ieesgo),
    /// GAST.
    Gast(Gast),
    /// USRLOD CMLDBLU2, the composite load.
    Cmldblu2(Cmld),
    /// USRLOD ACMTBLU1, the stand-alone A/C motor.
    Acmtblu1(AcMotor),
    /// A model whose data is kept but that fidvr does not simulate (WSIEG1).
    Unmodelled {
        /// Model name.
        name: String,
        /// All numbers after the identifier.
        values: Vec<f64>,
    },
}

impl DynModel {
    /// The PSS/E model name.
    pub fn name(&self) -> &str {
        match self {
            DynModel::Genrou(_) => Genrou::MODEL,
            DynModel::Gensal(_) => Gensal::MODEL,
            DynModel::Gencls(_) => Gencls::MODEL,
            DynModel::Ieeet1(_) => Ieeet1::MODEL,
            DynModel::Exst1(_) => Exst1::MODEL,
            DynModel::Esst1a(..) => Esst1a::MODEL,
            DynModel::Sexs(_) => Sexs::MODEL,
            DynModel::Exdc1(_) => Exdc1::MODEL,
            DynModel::Tgov1(_) => Tgov1::MODEL,
            DynModel::Ieeeg1(..) => Ieeeg1::MODEL,
            DynModel::Ieesgo(_) => Ieesgo::MODEL,
            DynModel::Gast(_) => Gast::MODEL,
            DynModel::Cmldblu2(_) => "CMLDBLU2",
            DynModel::Acmtblu1(_) => AcMotor::MODEL,
            DynModel::Unmodelled { name, .. } => name,
        }
    }
}

/// One DYR record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DynRecord {
    /// Bus number.
    pub bus: u32,
    /// Machine or load identifier.
    pub id: String,
    /// The model.
    pub model: DynModel,
    /// First line of the record.
    pub line: usize,
}

/// Everything read from a DYR file.
#[derive(Debug, Clone, Serialize)]
pub struct DynamicData {
    /// Source name.
    pub source: String,
    /// Records in file order.
    pub records: Vec<DynRecord>,
    /// Warnings (skipped unknown models).
    pub warnings: Vec<String>,
}

impl DynamicData {
    /// Records of the unit or load `(bus, id)`.
    pub fn records_for(&self, bus: u32, id: &str) -> impl Iterator<Item = &DynRecord> {
        let id = id.to_string();
        self.records
            .iter()
            .filter(move |r| r.bus == bus && r.id == id)
    }
}

/// Reader options.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DyrOptions {
    /// Skip records of unknown models with a warning instead of failing.
    pub skip_unknown: bool,
}

/// Reads a DYR file from disk.
pub fn read_dyr_file(
    path: &std::path::Path,
    options: DyrOptions,
) -> Result<DynamicData, CaseError> {
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let bytes = std::fs::read(path).map_err(|e| CaseError::Io {
        file: path.display().to_string(),
        message: e.to_string(),
    })?;
    let text = match String::from_utf8(bytes) {
        Ok(t) => t,
        Err(e) => e.into_bytes().iter().map(|&b| b as char).collect(),
    };
    read_dyr(&text, &name, options)
}

/// A token with its line.
struct Token<'a> {
    text: &'a str,
    quoted: bool,
    line: usize,
}

/// Reads DYR text. `source` names the file in messages.
pub fn read_dyr(text: &str, source: &str, options: DyrOptions) -> Result<DynamicData, CaseError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut records = Vec::new();
    let mut warnings = Vec::new();
    let mut tokens: Vec<Token> = Vec::new();
    let mut fields = Vec::new();
    let mut last_line = 0;
    for (idx, line) in text.lines().enumerate() {
        last_line = idx + 1;
        let trimmed = line.trim_start();
        if trimmed.starts_with("//") || trimmed.starts_with('#') {
            continue;
        }
        let ended = split_fields(line, &mut fields);
        tokens.extend(
            fields
                .iter()
                .filter(|f| !f.text.is_empty() || f.quoted)
                .map(|f| Token {
                    text: f.text,
                    quoted: f.quoted,
                    line: idx + 1,
                }),
        );
        if ended && !tokens.is_empty() {
            if let Some(r) = record(&tokens, source, options, &mut warnings)? {
                records.push(r);
            }
            tokens.clear();
        }
    }
    if let Some(first) = tokens.first() {
        return Err(CaseError::UnexpectedEof {
            at: Location {
                file: source.to_string(),
                line: last_line,
            },
            record: "dynamic",
            what: format!(
                "the '/' that ends the record starting on line {}",
                first.line
            ),
        });
    }
    Ok(DynamicData {
        source: source.to_string(),
        records,
        warnings,
    })
}

fn field_error(
    source: &str,
    t: &Token,
    record: &'static str,
    field: &'static str,
    expected: &str,
) -> CaseError {
    CaseError::Field {
        at: Location {
            file: source.to_string(),
            line: t.line,
        },
        record,
        field,
        expected: expected.to_string(),
        found: t.text.to_string(),
    }
}

/// Static record-type names for error messages.
fn record_name(model: &str) -> &'static str {
    match model {
        "GENROU" => "GENROU",
        "GENSAL" => "GENSAL",
        "GENCLS" => "GENCLS",
        "IEEET1" => "IEEET1",
        "EXST1" => "EXST1",
        "ESST1A" => "ESST1A",
        "SEXS" => "SEXS",
        "EXDC1" => "EXDC1",
        "TGOV1" => "TGOV1",
        "IEEEG1" => "IEEEG1",
        "IEESGO" => "IEESGO",
        "GAST" => "GAST",
        "CMLDBLU2" => "CMLDBLU2",
        "ACMTBLU1" => "ACMTBLU1",
        "USRLOD" => "USRLOD",
        "WSIEG1" => "WSIEG1",
        _ => "dynamic",
    }
}

fn record(
    tokens: &[Token],
    source: &str,
    options: DyrOptions,
    warnings: &mut Vec<String>,
) -> Result<Option<DynRecord>, CaseError> {
    let at = |t: &Token| Location {
        file: source.to_string(),
        line: t.line,
    };
    let first = &tokens[0];
    let bus = parse_int(first.text)
        .filter(|b| (1..=999_999).contains(b))
        .ok_or_else(|| {
            field_error(
                source,
                first,
                "dynamic",
                "IBUS",
                "a bus number between 1 and 999999",
            )
        })? as u32;
    let Some(model_tok) = tokens.get(1) else {
        return Err(CaseError::MissingField {
            at: at(first),
            record: "dynamic",
            field: "model name",
            n_fields: 1,
        });
    };
    let model = model_tok.text.trim().to_ascii_uppercase();
    let Some(id_tok) = tokens.get(2) else {
        return Err(CaseError::MissingField {
            at: at(first),
            record: record_name(&model),
            field: "ID",
            n_fields: 2,
        });
    };
    let id = id_tok.text.trim().to_string();
    let rec = record_name(&model);
    let numbers = |from: usize| -> Result<Vec<f64>, CaseError> {
        tokens[from..]
            .iter()
            .map(|t| {
                if t.quoted {
                    return Err(field_error(source, t, rec, "CON", "a number"));
                }
                parse_float(t.text).ok_or_else(|| field_error(source, t, rec, "CON", "a number"))
            })
            .collect()
    };
    let exact =
        |values: &[f64], n_icons: usize, names: &'static [&'static str]| -> Result<(), CaseError> {
            let want = n_icons + names.len();
            if values.len() == want {
                return Ok(());
            }
            let t = tokens.last().unwrap_or(first);
            Err(CaseError::Field {
                at: at(first),
                record: rec,
                field: if values.len() < want {
                    names[(values.len().saturating_sub(n_icons)).min(names.len() - 1)]
                } else {
                    "/"
                },
                expected: format!(
                    "{want} parameters ({}{})",
                    if n_icons > 0 {
                        format!("{n_icons} ICONs, ")
                    } else {
                        String::new()
                    },
                    names.join(", ")
                ),
                found: format!("{} parameters ending with {}", values.len(), t.text),
            })
        };
    let icons = |values: &[f64], n: usize| -> Result<[i64; 2], CaseError> {
        let mut out = [0i64; 2];
        for (k, v) in values.iter().take(n).enumerate() {
            if v.fract() != 0.0 {
                return Err(field_error(
                    source,
                    &tokens[3 + k],
                    rec,
                    "ICON",
                    "an integer",
                ));
            }
            out[k] = *v as i64;
        }
        Ok(out)
    };
    macro_rules! simple {
        ($ty:ident, $variant:ident) => {{
            let v = numbers(3)?;
            exact(&v, 0, $ty::NAMES)?;
            DynModel::$variant($ty::from_cons(&v))
        }};
    }
    let model = match model.as_str() {
        "GENROU" => simple!(Genrou, Genrou),
        "GENSAL" => simple!(Gensal, Gensal),
        "GENCLS" => simple!(Gencls, Gencls),
        "IEEET1" => simple!(Ieeet1, Ieeet1),
        "EXST1" => simple!(Exst1, Exst1),
        "SEXS" => simple!(Sexs, Sexs),
        "EXDC1" => simple!(Exdc1, Exdc1),
        "TGOV1" => simple!(Tgov1, Tgov1),
        "IEESGO" => simple!(Ieesgo, Ieesgo),
        "GAST" => simple!(Gast, Gast),
        "ESST1A" => {
            let v = numbers(3)?;
            exact(&v, 2, Esst1a::NAMES)?;
            DynModel::Esst1a(Esst1a::from_cons(&v[2..]), icons(&v, 2)?)
        }
        "IEEEG1" => {
            let v = numbers(3)?;
            exact(&v, 2, Ieeeg1::NAMES)?;
            DynModel::Ieeeg1(Ieeeg1::from_cons(&v[2..]), icons(&v, 2)?)
        }
        "WSIEG1" => DynModel::Unmodelled {
            name: model.clone(),
            values: numbers(3)?,
        },
        "USRLOD" => {
            let Some(user) = tokens.get(3) else {
                return Err(CaseError::MissingField {
                    at: at(first),
                    record: rec,
                    field: "user model name",
                    n_fields: 3,
                });
            };
            let user_name = user.text.trim().to_ascii_uppercase();
            let v = numbers(4)?;
            // IT IM NI NC NS NV NX, then NI ICONs and NC CONs.
            if v.len() < 7 {
                return Err(CaseError::MissingField {
                    at: at(first),
                    record: record_name(&user_name),
                    field: "NC",
                    n_fields: v.len(),
                });
            }
            let ni = v[2];
            let nc = v[3];
            if ni.fract() != 0.0 || !(0.0..=1000.0).contains(&ni) {
                return Err(field_error(
                    source,
                    &tokens[6],
                    record_name(&user_name),
                    "NI",
                    "a count of ICONs",
                ));
            }
            if nc.fract() != 0.0 || !(0.0..=10000.0).contains(&nc) {
                return Err(field_error(
                    source,
                    &tokens[7],
                    record_name(&user_name),
                    "NC",
                    "a count of CONs",
                ));
            }
            let (ni, nc) = (ni as usize, nc as usize);
            if v.len() != 7 + ni + nc {
                return Err(CaseError::Field {
                    at: at(first),
                    record: record_name(&user_name),
                    field: "CON",
                    expected: format!("7 header values, NI = {ni} ICONs and NC = {nc} CONs"),
                    found: format!("{} values", v.len()),
                });
            }
            let icons: Vec<i64> = v[7..7 + ni].iter().map(|x| *x as i64).collect();
            let cons = &v[7 + ni..];
            match user_name.as_str() {
                "CMLDBLU2" => {
                    if nc != Cmld::N_CONS {
                        return Err(field_error(
                            source,
                            &tokens[7],
                            "CMLDBLU2",
                            "NC",
                            &format!("{} CONs", Cmld::N_CONS),
                        ));
                    }
                    DynModel::Cmldblu2(Cmld {
                        cons: cons.to_vec(),
                        icons,
                    })
                }
                "ACMTBLU1" => {
                    if nc != AcMotor::NAMES.len() {
                        return Err(field_error(
                            source,
                            &tokens[7],
                            "ACMTBLU1",
                            "NC",
                            &format!("{} CONs", AcMotor::NAMES.len()),
                        ));
                    }
                    DynModel::Acmtblu1(AcMotor::from_cons(cons))
                }
                _ if options.skip_unknown => {
                    warnings.push(format!(
                        "{source}:{}: skipped unknown user load model \"{user_name}\"",
                        first.line
                    ));
                    return Ok(None);
                }
                _ => {
                    return Err(CaseError::UnknownModel {
                        at: at(first),
                        model: format!("USRLOD {user_name}"),
                    })
                }
            }
        }
        _ if options.skip_unknown => {
            warnings.push(format!(
                "{source}:{}: skipped unknown dynamic model \"{model}\"",
                first.line
            ));
            return Ok(None);
        }
        _ => {
            return Err(CaseError::UnknownModel {
                at: at(first),
                model,
            })
        }
    };
    Ok(Some(DynRecord {
        bus,
        id,
        model,
        line: first.line,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multi_line_records_comments_and_user_models() {
        let text = "\u{feff}30 'GENROU'  1   3.7970  0.033  0.438  0.07
     5.8  0.0   2.134  2.049  0.319
     0.478  0.224  0.185  0.0943  0.4881/
//31 'IEEET1' 1 0 5 0.06 5.2 -4.16 1 0.83 0.04 1 0 2.8 0.041 3.8 0.368 /
30 'IEEEG1'  1   0  0  20.0 0 0 0.1 0.1 -0.5 10 0.4 0.32 0.27 0 10 0 0 0.13 0.25 0 0.12 0.48 0 /
504, 'USRLOD', 2, 'ACMTBLU1', 12, 1, 0, 35, 9, 29, 16, 0.033,   0.40,  0.02,0.05,   0,   0.98,   0.5,   0.124,   0.114, 0.3,  0.0, 1.0, 6.0, 2.0, 12.0, 3.2, 11.0,  2.5, 0.86, 0.20, 0.95, 1.0,    -3.3,    0.5,   0.4,   0.65, 0.55,   15,  1.0,  2.9, 0.0,  0.5,  0.02,  0.90,  5.0 /
";
        let d = read_dyr(text, "t.dyr", DyrOptions::default()).unwrap();
        assert_eq!(d.records.len(), 3);
        let DynModel::Genrou(g) = &d.records[0].model else {
            panic!()
        };
        assert_eq!((g.h, g.s12, g.xd_pp, g.xl), (5.8, 0.4881, 0.224, 0.185));
        let DynModel::Ieeeg1(p, icons) = &d.records[1].model else {
            panic!()
        };
        assert_eq!((p.k, p.pmax, p.k8, *icons), (20.0, 10.0, 0.0, [0, 0]));
        assert_eq!(d.records[2].line, 6);
        let DynModel::Acmtblu1(m) = &d.records[2].model else {
            panic!()
        };
        assert_eq!((m.vstall, m.frst, m.ttr2), (0.5, 0.2, 5.0));
    }

    #[test]
    fn wrong_parameter_count_names_the_missing_field() {
        let err = read_dyr(
            "10 'TGOV1' 1 0.05 0.5 1.0 0.0 2.1 7.0 /\n",
            "g.dyr",
            DyrOptions::default(),
        )
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "g.dyr:1: TGOV1 record: field Dt expected 7 parameters (R, T1, VMAX, VMIN, T2, T3, Dt), got \"6 parameters ending with 7.0\""
        );
    }

    #[test]
    fn bad_number_names_file_and_line() {
        let err =
            read_dyr("10 'GENCLS' 1 5.0\n x /\n", "g.dyr", DyrOptions::default()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "g.dyr:2: GENCLS record: field CON expected a number, got \"x\""
        );
    }

    #[test]
    fn unknown_models_error_or_skip() {
        let text = "10 'FOO' 1 1 2 3 /\n10 'GENCLS' 1 5.0 0.0 /\n";
        let err = read_dyr(text, "u.dyr", DyrOptions::default()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "u.dyr:1: unknown dynamic model \"FOO\" (pass skip_unknown to skip it with a warning)"
        );
        let d = read_dyr(text, "u.dyr", DyrOptions { skip_unknown: true }).unwrap();
        assert_eq!(d.records.len(), 1);
        assert_eq!(
            d.warnings,
            vec!["u.dyr:1: skipped unknown dynamic model \"FOO\"".to_string()]
        );
    }

    #[test]
    fn unterminated_record() {
        let err = read_dyr("10 'GENCLS' 1 5.0 0.0\n", "u.dyr", DyrOptions::default()).unwrap_err();
        assert!(
            err.to_string()
                .contains("the '/' that ends the record starting on line 1"),
            "{err}"
        );
    }
}
