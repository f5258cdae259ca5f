//! The case data model: what a PSS/E RAW file holds, in PSS/E's own units.
//!
//! Values are kept as the file gives them (MW, Mvar, kV, per unit on the stated bases, degrees);
//! [`crate::network`] converts them to a per-unit network model on the system base. Every record
//! remembers its source line so later stages can point back into the file.

pub mod dyr;
pub mod raw;
pub mod tokens;

use serde::Serialize;

/// PSS/E bus type code (`IDE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum BusKind {
    /// 1: load bus (no generator boundary condition).
    Pq,
    /// 2: generator bus (voltage-controlled when a unit is in service).
    Pv,
    /// 3: swing bus.
    Swing,
    /// 4: disconnected (isolated) bus.
    Isolated,
}

impl BusKind {
    /// The PSS/E `IDE` code.
    pub fn code(self) -> i64 {
        match self {
            BusKind::Pq => 1,
            BusKind::Pv => 2,
            BusKind::Swing => 3,
            BusKind::Isolated => 4,
        }
    }
}

/// Case identification (the first three lines).
#[derive(Debug, Clone, Serialize)]
pub struct CaseId {
    /// `IC`: 0 base case, 1 add to existing case.
    pub ic: i64,
    /// `SBASE`: system MVA base.
    pub sbase_mva: f64,
    /// `REV`: the RAW format version (30 or 33).
    pub revision: u32,
    /// `BASFRQ`: system base frequency in Hz (60 when absent).
    pub base_frequency_hz: f64,
    /// The two title lines.
    pub titles: [String; 2],
}

/// A bus record.
#[derive(Debug, Clone, Serialize)]
pub struct Bus {
    /// `I`: bus number.
    pub number: u32,
    /// `NAME`.
    pub name: String,
    /// `BASKV`: base voltage in kV (0 is read as 1 kV would be meaningless; kept as given).
    pub base_kv: f64,
    /// `IDE`.
    pub kind: BusKind,
    /// `AREA`.
    pub area: u32,
    /// `ZONE`.
    pub zone: u32,
    /// `OWNER`.
    pub owner: u32,
    /// `VM`: stored voltage magnitude, pu.
    pub vm_pu: f64,
    /// `VA`: stored voltage angle, degrees.
    pub va_deg: f64,
    /// Source line.
    pub line: usize,
}

/// A load record. Consumption convention: positive P and Q are drawn from the bus.
#[derive(Debug, Clone, Serialize)]
pub struct Load {
    /// `I`: bus number.
    pub bus: u32,
    /// `ID`.
    pub id: String,
    /// `STATUS`.
    pub in_service: bool,
    /// `AREA`.
    pub area: u32,
    /// `ZONE`.
    pub zone: u32,
    /// `PL`, MW (constant power).
    pub p_mw: f64,
    /// `QL`, Mvar (constant power).
    pub q_mvar: f64,
    /// `IP`, MW at 1 pu voltage (constant current).
    pub ip_mw: f64,
    /// `IQ`, Mvar at 1 pu voltage (constant current; positive is inductive, like `QL`).
    pub iq_mvar: f64,
    /// `YP`, MW at 1 pu voltage (constant admittance).
    pub yp_mw: f64,
    /// `YQ`, Mvar at 1 pu voltage (constant admittance; negative is inductive, as in PSS/E).
    pub yq_mvar: f64,
    /// `OWNER`.
    pub owner: u32,
    /// Source line.
    pub line: usize,
}

/// Where a fixed shunt came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ShuntOrigin {
    /// A v33 fixed shunt record.
    Record,
    /// The `GL`/`BL` fields of a v30 bus record.
    BusRecord,
}

/// A fixed shunt: admittance in MW and Mvar at 1 pu voltage (positive `b_mvar` is capacitive).
#[derive(Debug, Clone, Serialize)]
pub struct FixedShunt {
    /// Bus number.
    pub bus: u32,
    /// `ID` (`"1"` for shunts taken from v30 bus records).
    pub id: String,
    /// `STATUS`.
    pub in_service: bool,
    /// `GL`, MW at 1 pu.
    pub g_mw: f64,
    /// `BL`, Mvar at 1 pu.
    pub b_mvar: f64,
    /// Record or v30 bus fields.
    pub origin: ShuntOrigin,
    /// Source line.
    pub line: usize,
}

/// A generator record.
#[derive(Debug, Clone, Serialize)]
pub struct Generator {
    /// `I`: bus number.
    pub bus: u32,
    /// `ID`.
    pub id: String,
    /// `PG`, MW.
    pub pg_mw: f64,
    /// `QG`, Mvar.
    pub qg_mvar: f64,
    /// `QT`: maximum reactive output, Mvar.
    pub qmax_mvar: f64,
    /// `QB`: minimum reactive output, Mvar.
    pub qmin_mvar: f64,
    /// `VS`: voltage setpoint, pu.
    pub vs_pu: f64,
    /// `IREG`: regulated bus (0: own terminal).
    pub reg_bus: u32,
    /// `MBASE`: machine MVA base.
    pub mbase_mva: f64,
    /// `ZR`, `ZX`: machine impedance, pu on `MBASE` (used by dynamics, not by power flow).
    pub zsource_pu: (f64, f64),
    /// `RT`, `XT`: step-up transformer impedance, pu on `MBASE`.
    pub xfmr_pu: (f64, f64),
    /// `GTAP`: step-up transformer ratio, pu.
    pub gtap_pu: f64,
    /// `STAT`.
    pub in_service: bool,
    /// `RMPCT`: percent of the Mvar that regulate a remote bus.
    pub rmpct: f64,
    /// `PT`: maximum active output, MW.
    pub pmax_mw: f64,
    /// `PB`: minimum active output, MW.
    pub pmin_mw: f64,
    /// Source line.
    pub line: usize,
}

/// A non-transformer branch (pi line).
#[derive(Debug, Clone, Serialize)]
pub struct Branch {
    /// `I`: from bus.
    pub from: u32,
    /// `J`: to bus (the sign of a v30 metered-end flag removed).
    pub to: u32,
    /// `CKT`.
    pub ckt: String,
    /// `R`, pu.
    pub r_pu: f64,
    /// `X`, pu.
    pub x_pu: f64,
    /// `B`: total charging, pu.
    pub b_pu: f64,
    /// `RATEA`, `RATEB`, `RATEC`, MVA.
    pub rates_mva: [f64; 3],
    /// `GI`, `BI`: shunt at the from end, pu.
    pub shunt_from_pu: (f64, f64),
    /// `GJ`, `BJ`: shunt at the to end, pu.
    pub shunt_to_pu: (f64, f64),
    /// `ST`.
    pub in_service: bool,
    /// `LEN`.
    pub length: f64,
    /// Source line.
    pub line: usize,
}

/// The winding data of a transformer (line 3, 4 or 5 of the record).
#[derive(Debug, Clone, Serialize)]
pub struct Winding {
    /// `WINDV`: ratio or voltage, per `CW`; 0 when a `CW = 2` record leaves it out (meaning the
    /// bus base voltage).
    pub windv: f64,
    /// `NOMV`: nominal winding voltage, kV (0: the bus base voltage).
    pub nomv_kv: f64,
    /// `ANG`: phase shift, degrees.
    pub angle_deg: f64,
    /// `RATA`, `RATB`, `RATC`, MVA.
    pub rates_mva: [f64; 3],
    /// `COD`: control mode (taps are held at `WINDV`; control is not simulated).
    pub cod: i64,
    /// `CONT`: controlled bus.
    pub cont: i64,
    /// `RMA`, `RMI`, `VMA`, `VMI`.
    pub limits: [f64; 4],
    /// `NTP`: tap positions.
    pub ntp: i64,
    /// `TAB`: impedance correction table.
    pub tab: i64,
    /// `CR`, `CX`: load-drop compensation.
    pub comp: (f64, f64),
}

/// Winding I/O code `CW`: how `WINDV` is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum WindingCode {
    /// 1: off-nominal ratio in pu of the bus base voltage.
    RatioOfBusBase,
    /// 2: winding voltage in kV.
    Kilovolts,
    /// 3: off-nominal ratio in pu of the nominal winding voltage `NOMV`.
    RatioOfNominal,
}

/// Impedance I/O code `CZ`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ImpedanceCode {
    /// 1: R, X in pu on the system MVA base and the bus base voltages.
    SystemBase,
    /// 2: R, X in pu on the winding MVA base (`SBASE1-2`) and the nominal winding voltage.
    WindingBase,
    /// 3: R is the load loss in W, X the impedance magnitude in pu on the winding base.
    LoadLossWatts,
}

/// Magnetizing admittance I/O code `CM`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum MagnetizingCode {
    /// 1: `MAG1`, `MAG2` are G and B in pu on the system base.
    SystemBase,
    /// 2: `MAG1` is the no-load loss in W, `MAG2` the exciting current in pu on the winding base
    /// at nominal voltage.
    NoLoadLoss,
}

/// One winding-pair impedance: R, X and the winding MVA base (`SBASE1-2` etc.).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PairImpedance {
    /// `R`.
    pub r: f64,
    /// `X`.
    pub x: f64,
    /// `SBASE`, MVA.
    pub sbase_mva: f64,
}

/// A two- or three-winding transformer record.
#[derive(Debug, Clone, Serialize)]
pub struct Transformer {
    /// `I`, `J`, `K` (K = 0 for a two-winding transformer).
    pub buses: [u32; 3],
    /// `CKT`.
    pub ckt: String,
    /// `CW`.
    pub cw: WindingCode,
    /// `CZ`.
    pub cz: ImpedanceCode,
    /// `CM`.
    pub cm: MagnetizingCode,
    /// `MAG1`.
    pub mag1: f64,
    /// `MAG2`.
    pub mag2: f64,
    /// `NAME`.
    pub name: String,
    /// `STAT`: 0 out, 1 in; for three windings 2, 3, 4 take winding 2, 3, 1 out.
    pub status: i64,
    /// `R1-2, X1-2, SBASE1-2` and, for three windings, `R2-3 ...` and `R3-1 ...`.
    pub impedances: Vec<PairImpedance>,
    /// `VMSTAR`, `ANSTAR`: star-point voltage (three windings only).
    pub star: (f64, f64),
    /// Winding data: two or three entries.
    pub windings: Vec<Winding>,
    /// First source line.
    pub line: usize,
}

impl Transformer {
    /// Whether this is a three-winding transformer.
    pub fn is_three_winding(&self) -> bool {
        self.buses[2] != 0
    }
}

/// An area interchange record.
#[derive(Debug, Clone, Serialize)]
pub struct Area {
    /// `I`.
    pub number: u32,
    /// `ISW`: area slack bus.
    pub slack_bus: u32,
    /// `PDES`, MW.
    pub pdes_mw: f64,
    /// `PTOL`, MW.
    pub ptol_mw: f64,
    /// `ARNAME`.
    pub name: String,
}

/// A zone or owner record: a number and a name.
#[derive(Debug, Clone, Serialize)]
pub struct Named {
    /// Number.
    pub number: u32,
    /// Name.
    pub name: String,
}

/// A switched shunt record. The power flow holds it at `BINIT` (no switching).
#[derive(Debug, Clone, Serialize)]
pub struct SwitchedShunt {
    /// `I`.
    pub bus: u32,
    /// `MODSW`.
    pub modsw: i64,
    /// `STAT` (v33; v30 records are in service).
    pub in_service: bool,
    /// `VSWHI`, `VSWLO`, pu.
    pub band_pu: (f64, f64),
    /// `SWREM`: remotely regulated bus.
    pub swrem: u32,
    /// `BINIT`: initial admittance, Mvar at 1 pu.
    pub binit_mvar: f64,
    /// `(N, B)` blocks.
    pub blocks: Vec<(i64, f64)>,
    /// Source line.
    pub line: usize,
}

/// A block of records that was read past without being modelled.
#[derive(Debug, Clone, Serialize)]
pub struct SkippedBlock {
    /// The block name, e.g. `two-terminal DC`.
    pub block: &'static str,
    /// How many records it held.
    pub n_records: usize,
    /// Line of its first record.
    pub line: usize,
}

/// Everything read from one RAW file.
#[derive(Debug, Clone, Serialize)]
pub struct Case {
    /// The source name given to the reader.
    pub source: String,
    /// Case identification.
    pub id: CaseId,
    /// Buses, in file order.
    pub buses: Vec<Bus>,
    /// Loads.
    pub loads: Vec<Load>,
    /// Fixed shunts (v33 records and v30 bus GL/BL).
    pub fixed_shunts: Vec<FixedShunt>,
    /// Generators.
    pub generators: Vec<Generator>,
    /// Non-transformer branches.
    pub branches: Vec<Branch>,
    /// Transformers.
    pub transformers: Vec<Transformer>,
    /// Areas.
    pub areas: Vec<Area>,
    /// Zones.
    pub zones: Vec<Named>,
    /// Owners.
    pub owners: Vec<Named>,
    /// Switched shunts.
    pub switched_shunts: Vec<SwitchedShunt>,
    /// Blocks that were skipped (HVDC, FACTS, ...), each also reported as a warning.
    pub skipped: Vec<SkippedBlock>,
    /// Warnings raised while reading.
    pub warnings: Vec<String>,
}

impl Case {
    /// Index of the bus with number `number`, by linear search (use [`crate::network`] for fast
    /// lookups).
    pub fn bus(&self, number: u32) -> Option<&Bus> {
        self.buses.iter().find(|b| b.number == number)
    }

    /// Total in-service constant-power load, MW.
    pub fn total_load_mw(&self) -> f64 {
        self.loads
            .iter()
            .filter(|l| l.in_service)
            .map(|l| l.p_mw)
            .sum()
    }

    /// Total in-service scheduled generation, MW.
    pub fn total_generation_mw(&self) -> f64 {
        self.generators
            .iter()
            .filter(|g| g.in_service)
            .map(|g| g.pg_mw)
            .sum()
    }
}
