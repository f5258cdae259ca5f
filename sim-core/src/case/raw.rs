//! Reader for PSS/E RAW power-flow files, versions 30 and 33.
//!
//! The version comes from the `REV` field of the first line. Blocks are read in the order that
//! version defines; each ends with a line whose first field is `0`, and a line starting with `Q`
//! ends the data. Blocks fidvr does not model (HVDC, VSC, multi-terminal DC, FACTS, GNE,
//! induction machines, impedance-correction tables, multi-section lines, inter-area transfers)
//! are read past with a warning that names them and the number of records.

use std::collections::HashMap;
use std::path::Path;

use super::tokens::{split_fields, Field, Record};
use super::*;
use crate::error::{CaseError, Location};

/// The blocks of a RAW file, in no particular order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Block {
    Bus,
    Load,
    FixedShunt,
    Generator,
    Branch,
    Transformer,
    Area,
    TwoTerminalDc,
    VscDc,
    SwitchedShunt,
    ImpedanceCorrection,
    MultiTerminalDc,
    MultiSectionLine,
    Zone,
    InterAreaTransfer,
    Owner,
    Facts,
    Gne,
    InductionMachine,
}

impl Block {
    fn name(self) -> &'static str {
        match self {
            Block::Bus => "bus",
            Block::Load => "load",
            Block::FixedShunt => "fixed shunt",
            Block::Generator => "generator",
            Block::Branch => "branch",
            Block::Transformer => "transformer",
            Block::Area => "area",
            Block::TwoTerminalDc => "two-terminal DC",
            Block::VscDc => "VSC DC",
            Block::SwitchedShunt => "switched shunt",
            Block::ImpedanceCorrection => "impedance correction",
            Block::MultiTerminalDc => "multi-terminal DC",
            Block::MultiSectionLine => "multi-section line",
            Block::Zone => "zone",
            Block::InterAreaTransfer => "inter-area transfer",
            Block::Owner => "owner",
            Block::Facts => "FACTS device",
            Block::Gne => "GNE device",
            Block::InductionMachine => "induction machine",
        }
    }

    /// Why a skipped block is not modelled (for the warning).
    fn skip_reason(self) -> &'static str {
        match self {
            Block::TwoTerminalDc | Block::VscDc | Block::MultiTerminalDc => "HVDC is not modelled",
            Block::Facts => "FACTS devices are not modelled",
            Block::Gne => "GNE devices are not modelled",
            Block::InductionMachine => "induction machines in the RAW file are not modelled",
            Block::ImpedanceCorrection => {
                "impedance correction tables are not applied (taps are held at WINDV)"
            }
            Block::MultiSectionLine => "multi-section line groupings only affect reporting",
            Block::InterAreaTransfer => "inter-area transfers only affect area interchange control",
            _ => "not modelled",
        }
    }
}

const V30_BLOCKS: &[Block] = &[
    Block::Bus,
    Block::Load,
    Block::Generator,
    Block::Branch,
    Block::Transformer,
    Block::Area,
    Block::TwoTerminalDc,
    Block::VscDc,
    Block::SwitchedShunt,
    Block::ImpedanceCorrection,
    Block::MultiTerminalDc,
    Block::MultiSectionLine,
    Block::Zone,
    Block::InterAreaTransfer,
    Block::Owner,
    Block::Facts,
];

const V33_BLOCKS: &[Block] = &[
    Block::Bus,
    Block::Load,
    Block::FixedShunt,
    Block::Generator,
    Block::Branch,
    Block::Transformer,
    Block::Area,
    Block::TwoTerminalDc,
    Block::VscDc,
    Block::ImpedanceCorrection,
    Block::MultiTerminalDc,
    Block::MultiSectionLine,
    Block::Zone,
    Block::InterAreaTransfer,
    Block::Owner,
    Block::Facts,
    Block::SwitchedShunt,
    Block::Gne,
    Block::InductionMachine,
];

/// Reads a RAW file from disk. The file name (last path component) is used in messages.
pub fn read_raw_file(path: &Path) -> Result<Case, CaseError> {
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let bytes = std::fs::read(path).map_err(|e| CaseError::Io {
        file: path.display().to_string(),
        message: e.to_string(),
    })?;
    // RAW files are ASCII in practice; Latin-1 names are mapped byte-for-char rather than refused.
    let text = match String::from_utf8(bytes) {
        Ok(t) => t,
        Err(e) => e.into_bytes().iter().map(|&b| b as char).collect(),
    };
    read_raw(&text, &name)
}

/// Reads RAW text. `source` names the file in error messages.
pub fn read_raw(text: &str, source: &str) -> Result<Case, CaseError> {
    RawReader::new(text, source).read()
}

struct RawReader<'a> {
    lines: Vec<&'a str>,
    pos: usize,
    source: &'a str,
    fields: Vec<Field<'a>>,
    warnings: Vec<String>,
}

/// What a call to `next_record_line` found.
enum Next {
    /// A record line (its index into `lines`).
    Line(usize),
    /// The block terminator (`0`).
    EndOfBlock,
    /// `Q` or end of file: no more data.
    EndOfData,
}

impl<'a> RawReader<'a> {
    fn new(text: &'a str, source: &'a str) -> Self {
        RawReader {
            lines: text.lines().collect(),
            pos: 0,
            source,
            fields: Vec::new(),
            warnings: Vec::new(),
        }
    }

    fn at(&self, idx: usize) -> Location {
        Location {
            file: self.source.to_string(),
            line: idx + 1,
        }
    }

    fn eof_location(&self) -> Location {
        self.at(self.lines.len().saturating_sub(1))
    }

    /// Advances to the next line holding fields, classifying it. Comment-only and blank lines are
    /// passed over.
    fn next_record_line(&mut self) -> Next {
        while self.pos < self.lines.len() {
            let idx = self.pos;
            self.pos += 1;
            let line = self.lines[idx];
            let mut fields = std::mem::take(&mut self.fields);
            split_fields(line, &mut fields);
            let class = match fields.first() {
                None => None,
                Some(f) if !f.quoted && f.text.eq_ignore_ascii_case("q") => Some(Next::EndOfData),
                Some(f) if !f.quoted && super::tokens::parse_int(f.text) == Some(0) => {
                    Some(Next::EndOfBlock)
                }
                Some(_) => Some(Next::Line(idx)),
            };
            self.fields = fields;
            if let Some(c) = class {
                return c;
            }
        }
        Next::EndOfData
    }

    /// The next line of a multi-line record (any content, blank lines included, since PSS/E
    /// records have a fixed number of lines).
    fn continuation_line(&mut self, record: &'static str, what: &str) -> Result<usize, CaseError> {
        if self.pos >= self.lines.len() {
            return Err(CaseError::UnexpectedEof {
                at: self.eof_location(),
                record,
                what: what.to_string(),
            });
        }
        let idx = self.pos;
        self.pos += 1;
        Ok(idx)
    }

    fn read(mut self) -> Result<Case, CaseError> {
        let id = self.read_header()?;
        let blocks = match id.revision {
            30 => V30_BLOCKS,
            33 => V33_BLOCKS,
            _ => unreachable!("read_header checks the version"),
        };
        let v33 = id.revision == 33;
        let mut case = Case {
            source: self.source.to_string(),
            id,
            buses: Vec::new(),
            loads: Vec::new(),
            fixed_shunts: Vec::new(),
            generators: Vec::new(),
            branches: Vec::new(),
            transformers: Vec::new(),
            areas: Vec::new(),
            zones: Vec::new(),
            owners: Vec::new(),
            switched_shunts: Vec::new(),
            skipped: Vec::new(),
            warnings: Vec::new(),
        };
        // Loads default their area and zone to the bus's; filled in after the bus block.
        let mut bus_area_zone: HashMap<u32, (u32, u32)> = HashMap::new();
        let mut ended = false;
        for &block in blocks {
            if ended {
                break;
            }
            let mut n_records = 0usize;
            let mut first_line = 0usize;
            loop {
                let idx = match self.next_record_line() {
                    Next::Line(idx) => idx,
                    Next::EndOfBlock => break,
                    Next::EndOfData => {
                        ended = true;
                        break;
                    }
                };
                if n_records == 0 {
                    first_line = idx + 1;
                }
                n_records += 1;
                match block {
                    Block::Bus => {
                        let bus = self.bus(idx, v33, &mut case)?;
                        bus_area_zone.insert(bus.number, (bus.area, bus.zone));
                        case.buses.push(bus);
                    }
                    Block::Load => case.loads.push(self.load(idx, &bus_area_zone)?),
                    Block::FixedShunt => case.fixed_shunts.push(self.fixed_shunt(idx)?),
                    Block::Generator => case
                        .generators
                        .push(self.generator(idx, case.id.sbase_mva)?),
                    Block::Branch => case.branches.push(self.branch(idx, v33)?),
                    Block::Transformer => {
                        case.transformers
                            .push(self.transformer(idx, v33, case.id.sbase_mva)?)
                    }
                    Block::Area => case.areas.push(self.area(idx)?),
                    Block::Zone => case.zones.push(self.named(idx, "zone")?),
                    Block::Owner => case.owners.push(self.named(idx, "owner")?),
                    Block::SwitchedShunt => {
                        case.switched_shunts.push(self.switched_shunt(idx, v33)?)
                    }
                    Block::TwoTerminalDc | Block::VscDc => {
                        self.continuation_line(block.name(), "line 2 of 3")?;
                        self.continuation_line(block.name(), "line 3 of 3")?;
                    }
                    Block::MultiTerminalDc => self.skip_multi_terminal(idx)?,
                    Block::ImpedanceCorrection
                    | Block::MultiSectionLine
                    | Block::InterAreaTransfer
                    | Block::Facts
                    | Block::Gne
                    | Block::InductionMachine => {}
                }
            }
            if n_records > 0
                && !matches!(
                    block,
                    Block::Bus
                        | Block::Load
                        | Block::FixedShunt
                        | Block::Generator
                        | Block::Branch
                        | Block::Transformer
                        | Block::Area
                        | Block::Zone
                        | Block::Owner
                        | Block::SwitchedShunt
                )
            {
                self.warnings.push(format!(
                    "{}:{}: skipped {} {} record(s): {}",
                    self.source,
                    first_line,
                    n_records,
                    block.name(),
                    block.skip_reason()
                ));
                case.skipped.push(SkippedBlock {
                    block: block.name(),
                    n_records,
                    line: first_line,
                });
            }
        }
        case.warnings = std::mem::take(&mut self.warnings);
        // A header alone (an empty or cut-off file) is no case: it "solved" with no bus.
        if case.buses.is_empty() {
            return Err(CaseError::Reference {
                at: self.eof_location(),
                record: "bus",
                message: "no bus records: the file is empty or cut off after its header".into(),
            });
        }
        validate_references(&case)?;
        Ok(case)
    }

    fn read_header(&mut self) -> Result<CaseId, CaseError> {
        let Some(&first) = self.lines.first() else {
            return Err(CaseError::UnexpectedEof {
                at: self.at(0),
                record: "case identification",
                what: "the case identification record".into(),
            });
        };
        let mut fields = Vec::new();
        split_fields(first, &mut fields);
        let rec = Record::new(&fields, self.source, 1, "case identification");
        let ic = rec.int_or(0, "IC", 0)?;
        let sbase = rec.float_or(1, "SBASE", 100.0)?;
        if sbase <= 0.0 {
            return Err(rec.error("SBASE", "a positive MVA base", rec.text(1)));
        }
        let rev_text = rec.text(2);
        let revision = if rev_text.is_empty() {
            30
        } else {
            rec.int(2, "REV")?
        };
        if revision != 30 && revision != 33 {
            return Err(CaseError::UnsupportedVersion {
                at: self.at(0),
                found: rev_text.to_string(),
            });
        }
        let basfrq = rec.float_or(5, "BASFRQ", 60.0)?;
        if basfrq <= 0.0 {
            return Err(rec.error("BASFRQ", "a positive frequency", rec.text(5)));
        }
        let title = |i: usize| {
            self.lines
                .get(i)
                .map_or(String::new(), |l| l.trim().to_string())
        };
        let titles = [title(1), title(2)];
        self.pos = 3.min(self.lines.len());
        Ok(CaseId {
            ic,
            sbase_mva: sbase,
            revision: revision as u32,
            base_frequency_hz: basfrq,
            titles,
        })
    }

    /// Splits line `idx` into `self.fields` and wraps it as a record.
    fn record(&mut self, idx: usize, name: &'static str) -> Record<'a, '_> {
        let mut fields = std::mem::take(&mut self.fields);
        split_fields(self.lines[idx], &mut fields);
        self.fields = fields;
        Record::new(&self.fields, self.source, idx + 1, name)
    }

    fn bus(&mut self, idx: usize, v33: bool, case: &mut Case) -> Result<Bus, CaseError> {
        let rec = self.record(idx, "bus");
        let number = rec.bus(0, "I")?;
        let name = rec.string_or(1, "");
        let base_kv = rec.float_or(2, "BASKV", 0.0)?;
        if base_kv < 0.0 {
            return Err(rec.error("BASKV", "a non-negative voltage in kV", rec.text(2)));
        }
        let kind = match rec.code_or(3, "IDE", 1, &[1, 2, 3, 4])? {
            1 => BusKind::Pq,
            2 => BusKind::Pv,
            3 => BusKind::Swing,
            _ => BusKind::Isolated,
        };
        let (gl, bl, area, zone, owner, vm, va);
        if v33 {
            area = rec.uint_or(4, "AREA", 1)?;
            zone = rec.uint_or(5, "ZONE", 1)?;
            owner = rec.uint_or(6, "OWNER", 1)?;
            vm = rec.float_or(7, "VM", 1.0)?;
            va = rec.float_or(8, "VA", 0.0)?;
            gl = 0.0;
            bl = 0.0;
        } else {
            gl = rec.float_or(4, "GL", 0.0)?;
            bl = rec.float_or(5, "BL", 0.0)?;
            area = rec.uint_or(6, "AREA", 1)?;
            zone = rec.uint_or(7, "ZONE", 1)?;
            vm = rec.float_or(8, "VM", 1.0)?;
            va = rec.float_or(9, "VA", 0.0)?;
            owner = rec.uint_or(10, "OWNER", 1)?;
        }
        if vm <= 0.0 {
            let f = if v33 { 7 } else { 8 };
            return Err(rec.error("VM", "a positive voltage magnitude in pu", rec.text(f)));
        }
        if gl != 0.0 || bl != 0.0 {
            case.fixed_shunts.push(FixedShunt {
                bus: number,
                id: "1".into(),
                in_service: true,
                g_mw: gl,
                b_mvar: bl,
                origin: ShuntOrigin::BusRecord,
                line: idx + 1,
            });
        }
        Ok(Bus {
            number,
            name,
            base_kv,
            kind,
            area,
            zone,
            owner,
            vm_pu: vm,
            va_deg: va,
            line: idx + 1,
        })
    }

    fn load(
        &mut self,
        idx: usize,
        bus_area_zone: &HashMap<u32, (u32, u32)>,
    ) -> Result<Load, CaseError> {
        let rec = self.record(idx, "load");
        let bus = rec.bus(0, "I")?;
        let (da, dz) = bus_area_zone.get(&bus).copied().unwrap_or((1, 1));
        Ok(Load {
            bus,
            id: rec.string_or(1, "1"),
            in_service: rec.code_or(2, "STATUS", 1, &[0, 1])? == 1,
            area: rec.uint_or(3, "AREA", da)?,
            zone: rec.uint_or(4, "ZONE", dz)?,
            p_mw: rec.float_or(5, "PL", 0.0)?,
            q_mvar: rec.float_or(6, "QL", 0.0)?,
            ip_mw: rec.float_or(7, "IP", 0.0)?,
            iq_mvar: rec.float_or(8, "IQ", 0.0)?,
            yp_mw: rec.float_or(9, "YP", 0.0)?,
            yq_mvar: rec.float_or(10, "YQ", 0.0)?,
            owner: rec.uint_or(11, "OWNER", 1)?,
            line: idx + 1,
        })
    }

    fn fixed_shunt(&mut self, idx: usize) -> Result<FixedShunt, CaseError> {
        let rec = self.record(idx, "fixed shunt");
        Ok(FixedShunt {
            bus: rec.bus(0, "I")?,
            id: rec.string_or(1, "1"),
            in_service: rec.code_or(2, "STATUS", 1, &[0, 1])? == 1,
            g_mw: rec.float_or(3, "GL", 0.0)?,
            b_mvar: rec.float_or(4, "BL", 0.0)?,
            origin: ShuntOrigin::Record,
            line: idx + 1,
        })
    }

    fn generator(&mut self, idx: usize, sbase: f64) -> Result<Generator, CaseError> {
        let rec = self.record(idx, "generator");
        let g = Generator {
            bus: rec.bus(0, "I")?,
            id: rec.string_or(1, "1"),
            pg_mw: rec.float_or(2, "PG", 0.0)?,
            qg_mvar: rec.float_or(3, "QG", 0.0)?,
            qmax_mvar: rec.float_or(4, "QT", 9999.0)?,
            qmin_mvar: rec.float_or(5, "QB", -9999.0)?,
            vs_pu: rec.float_or(6, "VS", 1.0)?,
            reg_bus: rec.bus_or_zero(7, "IREG")?,
            mbase_mva: rec.float_or(8, "MBASE", sbase)?,
            zsource_pu: (rec.float_or(9, "ZR", 0.0)?, rec.float_or(10, "ZX", 1.0)?),
            xfmr_pu: (rec.float_or(11, "RT", 0.0)?, rec.float_or(12, "XT", 0.0)?),
            gtap_pu: rec.float_or(13, "GTAP", 1.0)?,
            in_service: rec.int_or(14, "STAT", 1)? > 0,
            rmpct: rec.float_or(15, "RMPCT", 100.0)?,
            pmax_mw: rec.float_or(16, "PT", 9999.0)?,
            pmin_mw: rec.float_or(17, "PB", -9999.0)?,
            line: idx + 1,
        };
        if g.vs_pu <= 0.0 {
            return Err(rec.error("VS", "a positive voltage setpoint in pu", rec.text(6)));
        }
        if g.mbase_mva <= 0.0 {
            return Err(rec.error("MBASE", "a positive MVA base", rec.text(8)));
        }
        if g.qmax_mvar < g.qmin_mvar {
            return Err(rec.error(
                "QB",
                format!("a value not above QT = {}", g.qmax_mvar),
                rec.text(5),
            ));
        }
        Ok(g)
    }

    fn branch(&mut self, idx: usize, v33: bool) -> Result<Branch, CaseError> {
        let rec = self.record(idx, "branch");
        let from = rec.bus(0, "I")?;
        // v30 marks the metered end with a negative J.
        let j = rec.int(1, "J")?;
        if j == 0 || j.abs() > 999_999 {
            return Err(rec.error("J", "a bus number between 1 and 999999", rec.text(1)));
        }
        let to = j.unsigned_abs() as u32;
        let (st_idx, len_idx) = if v33 { (13, 15) } else { (13, 14) };
        let b = Branch {
            from,
            to,
            ckt: rec.string_or(2, "1"),
            r_pu: rec.float_or(3, "R", 0.0)?,
            x_pu: rec.float(4, "X")?,
            b_pu: rec.float_or(5, "B", 0.0)?,
            rates_mva: [
                rec.float_or(6, "RATEA", 0.0)?,
                rec.float_or(7, "RATEB", 0.0)?,
                rec.float_or(8, "RATEC", 0.0)?,
            ],
            shunt_from_pu: (rec.float_or(9, "GI", 0.0)?, rec.float_or(10, "BI", 0.0)?),
            shunt_to_pu: (rec.float_or(11, "GJ", 0.0)?, rec.float_or(12, "BJ", 0.0)?),
            in_service: rec.code_or(st_idx, "ST", 1, &[0, 1])? == 1,
            length: rec.float_or(len_idx, "LEN", 0.0)?,
            line: idx + 1,
        };
        if from == to {
            return Err(rec.error("J", format!("a bus other than I = {from}"), rec.text(1)));
        }
        Ok(b)
    }

    fn transformer(&mut self, idx: usize, v33: bool, sbase: f64) -> Result<Transformer, CaseError> {
        let rec = self.record(idx, "transformer");
        let i = rec.bus(0, "I")?;
        let j = rec.bus(1, "J")?;
        let k = rec.bus_or_zero(2, "K")?;
        let ckt = rec.string_or(3, "1");
        let cw = match rec.code_or(4, "CW", 1, &[1, 2, 3])? {
            1 => WindingCode::RatioOfBusBase,
            2 => WindingCode::Kilovolts,
            _ => WindingCode::RatioOfNominal,
        };
        let cz = match rec.code_or(5, "CZ", 1, &[1, 2, 3])? {
            1 => ImpedanceCode::SystemBase,
            2 => ImpedanceCode::WindingBase,
            _ => ImpedanceCode::LoadLossWatts,
        };
        let cm = match rec.code_or(6, "CM", 1, &[1, 2])? {
            1 => MagnetizingCode::SystemBase,
            _ => MagnetizingCode::NoLoadLoss,
        };
        let mag1 = rec.float_or(7, "MAG1", 0.0)?;
        let mag2 = rec.float_or(8, "MAG2", 0.0)?;
        let name = rec.string_or(10, "");
        let three = k != 0;
        let allowed: &[i64] = if three { &[0, 1, 2, 3, 4] } else { &[0, 1] };
        let status = rec.code_or(11, "STAT", 1, allowed)?;
        if i == j || (three && (k == i || k == j)) {
            return Err(rec.error("J", "distinct winding buses", rec.text(1)));
        }
        let n_windings = if three { 3 } else { 2 };
        let record_name = if three {
            "three-winding transformer"
        } else {
            "transformer"
        };

        // Line 2: impedances.
        let l2 = self.continuation_line(record_name, "line 2 (impedance data)")?;
        let rec = self.record(l2, record_name);
        let pair = |rec: &Record,
                    off: usize,
                    names: [&'static str; 3]|
         -> Result<PairImpedance, CaseError> {
            let p = PairImpedance {
                r: rec.float_or(off, names[0], 0.0)?,
                x: rec.float(off + 1, names[1])?,
                sbase_mva: rec.float_or(off + 2, names[2], sbase)?,
            };
            if p.sbase_mva <= 0.0 {
                return Err(rec.error(names[2], "a positive MVA base", rec.text(off + 2)));
            }
            Ok(p)
        };
        let mut impedances = vec![pair(&rec, 0, ["R1-2", "X1-2", "SBASE1-2"])?];
        let mut star = (1.0, 0.0);
        if three {
            impedances.push(pair(&rec, 3, ["R2-3", "X2-3", "SBASE2-3"])?);
            impedances.push(pair(&rec, 6, ["R3-1", "X3-1", "SBASE3-1"])?);
            star = (
                rec.float_or(9, "VMSTAR", 1.0)?,
                rec.float_or(10, "ANSTAR", 0.0)?,
            );
        }
        if cz == ImpedanceCode::LoadLossWatts {
            for (n, p) in impedances.iter().enumerate() {
                if p.r < 0.0 || p.x < 0.0 {
                    let name = ["X1-2", "X2-3", "X3-1"][n];
                    return Err(rec.error(
                        name,
                        "a non-negative loss and impedance magnitude for CZ=3",
                        &p.x.to_string(),
                    ));
                }
            }
        }

        // Winding lines.
        let mut windings = Vec::with_capacity(n_windings);
        for w in 0..n_windings {
            const NAMES: [[&str; 16]; 3] = [
                [
                    "WINDV1", "NOMV1", "ANG1", "RATA1", "RATB1", "RATC1", "COD1", "CONT1", "RMA1",
                    "RMI1", "VMA1", "VMI1", "NTP1", "TAB1", "CR1", "CX1",
                ],
                [
                    "WINDV2", "NOMV2", "ANG2", "RATA2", "RATB2", "RATC2", "COD2", "CONT2", "RMA2",
                    "RMI2", "VMA2", "VMI2", "NTP2", "TAB2", "CR2", "CX2",
                ],
                [
                    "WINDV3", "NOMV3", "ANG3", "RATA3", "RATB3", "RATC3", "COD3", "CONT3", "RMA3",
                    "RMI3", "VMA3", "VMI3", "NTP3", "TAB3", "CR3", "CX3",
                ],
            ];
            let n = &NAMES[w];
            let what = [
                "line 3 (winding 1)",
                "line 4 (winding 2)",
                "line 5 (winding 3)",
            ][w];
            let l = self.continuation_line(record_name, what)?;
            let rec = self.record(l, record_name);
            // For a two-winding transformer line 4 holds only WINDV2 and NOMV2.
            let full = three || w == 0;
            // An absent WINDV is ratio 1.0 (CW = 1, 3) or the bus base voltage (CW = 2), which
            // is stored as 0 and resolved in the network, where the bus base is known.
            let windv = if !rec.text(0).is_empty() {
                let v = rec.float(0, n[0])?;
                if v <= 0.0 {
                    return Err(rec.error(
                        n[0],
                        "a positive ratio or winding voltage",
                        rec.text(0),
                    ));
                }
                v
            } else if cw == WindingCode::Kilovolts {
                0.0
            } else {
                1.0
            };
            let wd = Winding {
                windv,
                nomv_kv: rec.float_or(1, n[1], 0.0)?,
                angle_deg: if full {
                    rec.float_or(2, n[2], 0.0)?
                } else {
                    0.0
                },
                rates_mva: if full {
                    [
                        rec.float_or(3, n[3], 0.0)?,
                        rec.float_or(4, n[4], 0.0)?,
                        rec.float_or(5, n[5], 0.0)?,
                    ]
                } else {
                    [0.0; 3]
                },
                cod: if full { rec.int_or(6, n[6], 0)? } else { 0 },
                cont: if full { rec.int_or(7, n[7], 0)? } else { 0 },
                limits: if full {
                    [
                        rec.float_or(8, n[8], 1.1)?,
                        rec.float_or(9, n[9], 0.9)?,
                        rec.float_or(10, n[10], 1.1)?,
                        rec.float_or(11, n[11], 0.9)?,
                    ]
                } else {
                    [1.1, 0.9, 1.1, 0.9]
                },
                ntp: if full { rec.int_or(12, n[12], 33)? } else { 33 },
                tab: if full { rec.int_or(13, n[13], 0)? } else { 0 },
                comp: if full {
                    (rec.float_or(14, n[14], 0.0)?, rec.float_or(15, n[15], 0.0)?)
                } else {
                    (0.0, 0.0)
                },
            };
            if wd.nomv_kv < 0.0 {
                return Err(rec.error(n[1], "a non-negative voltage in kV", rec.text(1)));
            }
            windings.push(wd);
        }
        let _ = v33; // v33 adds VECGRP and CNXA fields, which are not needed.
        Ok(Transformer {
            buses: [i, j, k],
            ckt,
            cw,
            cz,
            cm,
            mag1,
            mag2,
            name,
            status,
            impedances,
            star,
            windings,
            line: idx + 1,
        })
    }

    fn area(&mut self, idx: usize) -> Result<Area, CaseError> {
        let rec = self.record(idx, "area");
        Ok(Area {
            number: rec.uint_or(0, "I", 0)?,
            slack_bus: rec.bus_or_zero(1, "ISW")?,
            pdes_mw: rec.float_or(2, "PDES", 0.0)?,
            ptol_mw: rec.float_or(3, "PTOL", 10.0)?,
            name: rec.string_or(4, ""),
        })
    }

    fn named(&mut self, idx: usize, record: &'static str) -> Result<Named, CaseError> {
        let rec = self.record(idx, record);
        Ok(Named {
            number: rec.uint_or(0, "I", 0)?,
            name: rec.string_or(1, ""),
        })
    }

    fn switched_shunt(&mut self, idx: usize, v33: bool) -> Result<SwitchedShunt, CaseError> {
        let rec = self.record(idx, "switched shunt");
        let bus = rec.bus(0, "I")?;
        let modsw = rec.int_or(1, "MODSW", 1)?;
        let (in_service, base) = if v33 {
            (rec.code_or(3, "STAT", 1, &[0, 1])? == 1, 4)
        } else {
            (true, 2)
        };
        let vswhi = rec.float_or(base, "VSWHI", 1.0)?;
        let vswlo = rec.float_or(base + 1, "VSWLO", 1.0)?;
        let swrem = rec.bus_or_zero(base + 2, "SWREM")?;
        let binit = rec.float_or(base + 5, "BINIT", 0.0)?;
        let mut blocks = Vec::new();
        let names = [
            "N1", "B1", "N2", "B2", "N3", "B3", "N4", "B4", "N5", "B5", "N6", "B6", "N7", "B7",
            "N8", "B8",
        ];
        for s in 0..8 {
            let ni = base + 6 + 2 * s;
            if ni >= rec.len() {
                break;
            }
            let n = rec.int_or(ni, names[2 * s], 0)?;
            let b = rec.float_or(ni + 1, names[2 * s + 1], 0.0)?;
            if n != 0 {
                blocks.push((n, b));
            }
        }
        Ok(SwitchedShunt {
            bus,
            modsw,
            in_service,
            band_pu: (vswhi, vswlo),
            swrem,
            binit_mvar: binit,
            blocks,
            line: idx + 1,
        })
    }

    /// A multi-terminal DC record is one line plus NCONV + NDCBS + NDCLN lines.
    fn skip_multi_terminal(&mut self, idx: usize) -> Result<(), CaseError> {
        let rec = self.record(idx, "multi-terminal DC");
        let mut n = 0i64;
        for (f, name) in [(1, "NCONV"), (2, "NDCBS"), (3, "NDCLN")] {
            let v = rec.int(f, name)?;
            if !(0..=1000).contains(&v) {
                return Err(rec.error(name, "a count between 0 and 1000", rec.text(f)));
            }
            n += v;
        }
        for _ in 0..n {
            self.continuation_line("multi-terminal DC", "converter, DC bus or DC link line")?;
        }
        Ok(())
    }
}

/// Checks that every record refers to existing buses and that bus numbers are unique.
fn validate_references(case: &Case) -> Result<(), CaseError> {
    let mut buses: HashMap<u32, usize> = HashMap::with_capacity(case.buses.len());
    for b in &case.buses {
        if let Some(prev) = buses.insert(b.number, b.line) {
            return Err(CaseError::Reference {
                at: Location {
                    file: case.source.clone(),
                    line: b.line,
                },
                record: "bus",
                message: format!("bus {} is defined twice (first on line {prev})", b.number),
            });
        }
    }
    let check =
        |bus: u32, line: usize, record: &'static str, field: &str| -> Result<(), CaseError> {
            if bus == 0 || buses.contains_key(&bus) {
                Ok(())
            } else {
                Err(CaseError::Reference {
                    at: Location {
                        file: case.source.clone(),
                        line,
                    },
                    record,
                    message: format!("field {field}: bus {bus} is not defined in the bus data"),
                })
            }
        };
    for l in &case.loads {
        check(l.bus, l.line, "load", "I")?;
    }
    for s in &case.fixed_shunts {
        check(s.bus, s.line, "fixed shunt", "I")?;
    }
    for g in &case.generators {
        check(g.bus, g.line, "generator", "I")?;
        check(g.reg_bus, g.line, "generator", "IREG")?;
    }
    for b in &case.branches {
        check(b.from, b.line, "branch", "I")?;
        check(b.to, b.line, "branch", "J")?;
    }
    for t in &case.transformers {
        for (n, name) in t.buses.iter().zip(["I", "J", "K"]) {
            check(*n, t.line, "transformer", name)?;
        }
    }
    for s in &case.switched_shunts {
        check(s.bus, s.line, "switched shunt", "I")?;
    }
    // A second record of the same load, machine, branch or transformer would count twice
    // (an 11th generator in a 10-unit case): refused, as PSS/E refuses it.
    let twice =
        |record: &'static str, what: String, line: usize, first: usize| CaseError::Reference {
            at: Location {
                file: case.source.clone(),
                line,
            },
            record,
            message: format!("{what} is defined twice (first on line {first})"),
        };
    let mut seen: HashMap<(u32, String), usize> = HashMap::new();
    for l in &case.loads {
        if let Some(first) = seen.insert((l.bus, l.id.trim().to_string()), l.line) {
            return Err(twice(
                "load",
                format!("load '{}' at bus {}", l.id.trim(), l.bus),
                l.line,
                first,
            ));
        }
    }
    seen.clear();
    for g in &case.generators {
        if let Some(first) = seen.insert((g.bus, g.id.trim().to_string()), g.line) {
            return Err(twice(
                "generator",
                format!("generator '{}' at bus {}", g.id.trim(), g.bus),
                g.line,
                first,
            ));
        }
    }
    let mut seen: HashMap<([u32; 3], String), usize> = HashMap::new();
    for b in &case.branches {
        // A branch from I to J is the branch from J to I (a negative J only marks the metered
        // end).
        let (i, j) = (b.from, b.to);
        let key = ([i.min(j), i.max(j), 0], b.ckt.trim().to_string());
        if let Some(first) = seen.insert(key, b.line) {
            return Err(twice(
                "branch",
                format!("branch {i}-{j} circuit '{}'", b.ckt.trim()),
                b.line,
                first,
            ));
        }
    }
    for t in &case.transformers {
        let mut buses = t.buses;
        buses.sort_unstable();
        if let Some(first) = seen.insert((buses, format!("T{}", t.ckt.trim())), t.line) {
            return Err(twice(
                "transformer",
                format!(
                    "transformer {}-{}-{} circuit '{}'",
                    t.buses[0],
                    t.buses[1],
                    t.buses[2],
                    t.ckt.trim()
                ),
                t.line,
                first,
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINI_V30: &str = "0,   100.00, 30, 0, 1,  60.00     / test case
TITLE ONE
TITLE TWO
    1,'ONE, A',  230.0000,3,     0.000,    10.000,   1,   1,1.0500,   0.0000,   1
    2,'TWO  ',  230.0000,2,     0.000,     0.000,   1,   2,1.0200,  -2.0000,   1
    3,'THREE', 115.0000,1,     0.000,     0.000,   2,   2,1.0000,  -4.0000,   1
0 / END OF BUS DATA, BEGIN LOAD DATA
    3,'1 ',1,,,   100.000,    30.000,     0.000,     0.000,     0.000,     0.000,   1
0 / END OF LOAD DATA, BEGIN GENERATOR DATA
    1,'1 ',  50.0, 0.0, 999.0, -999.0, 1.05, 0, 100.0
    2,'1 ',  60.0, 0.0, 50.0, -50.0, 1.02, 0, 100.0, 0.0, 0.2
0 / END OF GENERATOR DATA, BEGIN BRANCH DATA
    1,    -2,'1 ', 0.01, 0.1, 0.02, 100.0, 0, 0, 0, 0, 0, 0, 1
0 / END OF BRANCH DATA, BEGIN TRANSFORMER DATA
    2,     3,     0,'T1',1,1,1,  0.00000,  -0.01000,2,'XFMR A  ',1,   1,1.0000
 0.00000, 0.05200, 100.00
0.97500,230.000,   2.000,   0.00,   0.00,   0.00,1,     3, 1.10000, 0.90000, 1.10000, 0.90000, 33, 0, 0.00000, 0.00000
1.00000,115.000
0 / END OF TRANSFORMER DATA, BEGIN AREA DATA
   1,    1,   0.000,     5.000,'AREA 1'
0 / END OF AREA DATA, BEGIN TWO-TERMINAL DC DATA
    1,1, 5.0, 100.0, 500.0, 0.0, 0.0, 0.0, 'R', 0.0, 20, 1.0
    2, 1, 15.0, 10.0, 5.0, 2.0, 0.0, 0.0, 500.0, 1.0, 1.0, 1.1, 0.9, 0.00625, 0, 0, 0, '1', 0.0
    3, 1, 18.0, 16.0, 5.0, 2.0, 0.0, 0.0, 500.0, 1.0, 1.0, 1.1, 0.9, 0.00625, 0, 0, 0, '1', 0.0
0 / END OF TWO-TERMINAL DC DATA, BEGIN VSC DC DATA
0 / END OF VSC DC DATA, BEGIN SWITCHED SHUNT DATA
    3, 1, 1.05, 0.95, 0, 100.0, '', 20.0, 2, 10.0, 1, 5.0
0 / END OF SWITCHED SHUNT DATA
Q
";

    #[test]
    fn reads_a_small_v30_case() {
        let case = read_raw(MINI_V30, "mini.raw").unwrap();
        assert_eq!(case.id.revision, 30);
        assert_eq!(case.id.titles[0], "TITLE ONE");
        assert_eq!(case.buses.len(), 3);
        assert_eq!(case.buses[0].name, "ONE, A");
        assert_eq!(case.buses[0].kind, BusKind::Swing);
        // v30 BL in the bus record becomes a fixed shunt.
        assert_eq!(case.fixed_shunts.len(), 1);
        assert_eq!(case.fixed_shunts[0].b_mvar, 10.0);
        // Defaulted load area/zone take the bus's.
        assert_eq!((case.loads[0].area, case.loads[0].zone), (2, 2));
        assert_eq!(case.generators[1].zsource_pu, (0.0, 0.2));
        assert_eq!(case.generators[0].zsource_pu, (0.0, 1.0));
        // Negative J is the metered-end flag.
        assert_eq!(case.branches[0].to, 2);
        let t = &case.transformers[0];
        assert_eq!(t.windings.len(), 2);
        assert_eq!(t.windings[0].windv, 0.975);
        assert_eq!(t.windings[0].angle_deg, 2.0);
        assert_eq!(t.windings[1].nomv_kv, 115.0);
        assert_eq!(t.mag2, -0.01);
        assert_eq!(t.name, "XFMR A");
        assert_eq!(case.areas[0].name, "AREA 1");
        assert_eq!(case.switched_shunts[0].blocks, vec![(2, 10.0), (1, 5.0)]);
        assert_eq!(case.skipped.len(), 1);
        assert!(
            case.warnings[0].contains("two-terminal DC"),
            "{:?}",
            case.warnings
        );
        assert!(case.warnings[0].contains("HVDC"));
    }

    #[test]
    fn error_names_file_line_record_and_field() {
        let bad = MINI_V30.replace("0.01, 0.1, 0.02", "0.01, 1.0.0, 0.02");
        let err = read_raw(&bad, "mini.raw").unwrap_err();
        assert_eq!(
            err.to_string(),
            "mini.raw:13: branch record: field X expected a number, got \"1.0.0\""
        );
    }

    /// A second record of the same machine, load or branch is refused with both lines (it
    /// used to count twice); parallel circuits with their own ids are fine.
    #[test]
    fn a_record_defined_twice_is_an_error() {
        let gen = "    2,'1 ',  60.0, 0.0, 50.0, -50.0, 1.02, 0, 100.0, 0.0, 0.2\n";
        let doubled = MINI_V30.replacen(gen, &format!("{gen}{gen}"), 1);
        assert_ne!(doubled, MINI_V30);
        let err = read_raw(&doubled, "mini.raw").unwrap_err();
        assert_eq!(
            err.to_string(),
            "mini.raw:12: generator record: generator '1' at bus 2 is defined twice (first on line 11)"
        );
        let line = "    1,    -2,'1 ', 0.01, 0.1, 0.02, 100.0, 0, 0, 0, 0, 0, 0, 1\n";
        let reversed = "    2,     1,'1 ', 0.01, 0.1, 0.02, 100.0, 0, 0, 0, 0, 0, 0, 1\n";
        let err = read_raw(
            &MINI_V30.replacen(line, &format!("{line}{reversed}"), 1),
            "mini.raw",
        )
        .unwrap_err();
        assert!(
            err.to_string()
                .contains("branch 2-1 circuit '1' is defined twice"),
            "{err}"
        );
        let parallel = reversed.replace("'1 '", "'2 '");
        read_raw(
            &MINI_V30.replacen(line, &format!("{line}{parallel}"), 1),
            "mini.raw",
        )
        .unwrap();
    }

    #[test]
    fn a_header_without_buses_is_an_error() {
        let header: String = MINI_V30.lines().take(3).collect::<Vec<_>>().join("\n");
        let err = read_raw(&header, "head.raw").unwrap_err();
        assert!(err.to_string().contains("no bus records"), "{err}");
    }

    #[test]
    fn truncated_transformer_is_an_error() {
        let cut: String = MINI_V30.lines().take(15).collect::<Vec<_>>().join("\n");
        let err = read_raw(&cut, "cut.raw").unwrap_err();
        assert!(matches!(err, CaseError::UnexpectedEof { .. }), "{err}");
        assert!(err
            .to_string()
            .starts_with("cut.raw:15: unexpected end of file in transformer data"));
    }

    #[test]
    fn unknown_bus_reference() {
        let bad = MINI_V30.replace("    3,'1 ',1,,,", "    7,'1 ',1,,,");
        let err = read_raw(&bad, "mini.raw").unwrap_err();
        assert_eq!(
            err.to_string(),
            "mini.raw:8: load record: field I: bus 7 is not defined in the bus data"
        );
    }

    #[test]
    fn unsupported_version() {
        let bad = MINI_V30.replacen(" 30,", " 29,", 1);
        let err = read_raw(&bad, "mini.raw").unwrap_err();
        assert!(
            err.to_string().contains("REV expected one of 30, 33"),
            "{err}"
        );
    }

    #[test]
    fn three_winding_transformer() {
        let text = "0, 100.0, 33, 0, 1, 60.0
a
b
 1,'A', 230.0, 3, 1, 1, 1, 1.0, 0.0
 2,'B', 115.0, 1, 1, 1, 1, 1.0, 0.0
 3,'C', 13.8, 1, 1, 1, 1, 1.0, 0.0
0 / END OF BUS DATA
0 / END OF LOAD DATA
 2, '1', 1, 0.5, 2.0
0 / END OF FIXED SHUNT DATA
0 / END OF GENERATOR DATA
0 / END OF BRANCH DATA
 1, 2, 3, '1', 2, 2, 1, 0.0, 0.0, 2, 'T3', 1, 1, 1.0, 0, 1.0, 0, 1.0, 0, 1.0, '            '
 0.001, 0.08, 200.0, 0.002, 0.05, 100.0, 0.001, 0.12, 100.0, 1.01, -3.0
 235.0, 230.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 1.1, 0.9, 1.1, 0.9, 33, 0, 0.0, 0.0, 0.0
 115.0, 115.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 1.1, 0.9, 1.1, 0.9, 33, 0, 0.0, 0.0, 0.0
 13.8, 13.8, 30.0, 0.0, 0.0, 0.0, 0, 0, 1.1, 0.9, 1.1, 0.9, 33, 0, 0.0, 0.0, 0.0
0 / END OF TRANSFORMER DATA
";
        let case = read_raw(text, "t3.raw").unwrap();
        assert_eq!(case.id.revision, 33);
        let t = &case.transformers[0];
        assert!(t.is_three_winding());
        assert_eq!(t.impedances[1].x, 0.05);
        assert_eq!(t.star, (1.01, -3.0));
        assert_eq!(t.windings[2].angle_deg, 30.0);
        assert_eq!(t.cw, WindingCode::Kilovolts);
        assert_eq!(case.fixed_shunts[0].b_mvar, 2.0);
        // The file ends without the remaining blocks: they are empty, not an error.
        assert!(case.switched_shunts.is_empty());
    }
}
