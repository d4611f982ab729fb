//! Loading a recorded `raw` stream for the replay instrument: an MCAP log (its `raw`
//! channel) or a CSV as `steadytip export --channel raw` writes it. Values come back bit for
//! bit: the logger's JSON and the export's CSV print f64 round-trip exact, and a non-finite
//! value (logged `null`, exported `NaN`) is the canonical NaN the simulator wrote.

use crate::BridgeError;
use std::collections::BTreeMap;
use std::path::Path;
use steadytip_contract::{Header, RawSample};

/// Column name (`steadytip_record::flatten_columns`, as `steadytip export` writes them) →
/// its text, for one sample.
type Row = BTreeMap<String, String>;

struct Fields<'a> {
    row: &'a Row,
    file: &'a Path,
    line: usize,
}

impl Fields<'_> {
    fn text(&self, name: &str) -> Result<&str, BridgeError> {
        self.row.get(name).map(String::as_str).ok_or_else(|| {
            BridgeError::Input(format!(
                "{}: sample {}: no field {name:?} (a raw recording needs every RawSample field)",
                self.file.display(),
                self.line
            ))
        })
    }
    fn f64(&self, name: &str) -> Result<f64, BridgeError> {
        let t = self.text(name)?;
        if t.eq_ignore_ascii_case("nan") {
            return Ok(f64::NAN);
        }
        t.parse().map_err(|e| {
            BridgeError::Input(format!(
                "{}: sample {}: field {name:?} = {t:?}: {e}",
                self.file.display(),
                self.line
            ))
        })
    }
    fn uint(&self, name: &str) -> Result<u64, BridgeError> {
        let t = self.text(name)?;
        t.parse().map_err(|e| {
            BridgeError::Input(format!(
                "{}: sample {}: field {name:?} = {t:?} is not an unsigned integer: {e}",
                self.file.display(),
                self.line
            ))
        })
    }
    fn arr<const N: usize>(&self, name: &str) -> Result<[f64; N], BridgeError> {
        let mut a = [0.0; N];
        for (i, x) in a.iter_mut().enumerate() {
            *x = self.f64(&format!("{name}.{i}"))?;
        }
        Ok(a)
    }
    fn raw(&self) -> Result<RawSample, BridgeError> {
        let u32_of = |name: &str| -> Result<u32, BridgeError> {
            let v = self.uint(name)?;
            u32::try_from(v).map_err(|_| {
                BridgeError::Input(format!(
                    "{}: sample {}: field {name:?} = {v} does not fit 32 bits",
                    self.file.display(),
                    self.line
                ))
            })
        };
        Ok(RawSample {
            header: Header {
                seq: self.uint("seq")?,
                t_sample_ns: self.uint("t_sample_ns")?,
                t_pub_ns: [0; 5],
                flags: u32_of("flags")?,
                pub_count: 0,
            },
            accel_v: self.arr("accel_v")?,
            mag_v: self.arr("mag_v")?,
            temp_v: self.f64("temp_v")?,
            tracker_tip_pos_m: self.arr("tracker_tip_pos_m")?,
            tracker_handle_pos_m: self.arr("tracker_handle_pos_m")?,
            tracker_handle_quat: self.arr("tracker_handle_quat")?,
            tracker_valid: u32_of("tracker_valid")?,
            // Logs from before the gyroscope field have neither: no gyroscope.
            gyro_valid: u32_of("gyro_valid").unwrap_or(0),
            gyro_rad_s: self.arr("gyro_rad_s").unwrap_or([0.0; 3]),
        })
    }
}

/// The recorded raw samples in seq order, each seq once (a restarted logger's overlap and
/// anything out of order dropped). Refuses an empty stream and a stream whose sample times
/// go backwards (it cannot be played at its rate), naming the file.
pub fn load(path: &Path) -> Result<Vec<RawSample>, BridgeError> {
    let mut head = [0u8; 8];
    let is_mcap = std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
        .map(|_| head[1..5] == *b"MCAP")
        .unwrap_or(false);
    let mut rows: Vec<RawSample> = Vec::new();
    let mut push = |r: RawSample| {
        if rows.last().is_none_or(|l| r.header.seq > l.header.seq) {
            rows.push(r);
        }
    };
    if is_mcap {
        let reader =
            steadytip_record::read_messages(path).map_err(|e| BridgeError::Input(e.to_string()))?;
        for (i, m) in reader.enumerate() {
            let m = m.map_err(|e| BridgeError::Input(e.to_string()))?;
            if m.topic != "raw" {
                continue;
            }
            let v = m.json().map_err(|e| BridgeError::Input(e.to_string()))?;
            let mut cells = Vec::new();
            steadytip_record::flatten_columns("", &v, &mut cells);
            let row: Row = cells.into_iter().collect();
            push(
                Fields {
                    row: &row,
                    file: path,
                    line: i,
                }
                .raw()?,
            );
        }
    } else {
        let mut rd = csv::ReaderBuilder::new()
            .has_headers(true)
            .from_path(path)
            .map_err(|e| BridgeError::Input(format!("{}: {e}", path.display())))?;
        let names: Vec<String> = rd
            .headers()
            .map_err(|e| BridgeError::Input(format!("{}: header row: {e}", path.display())))?
            .iter()
            .map(|s| s.trim().to_string())
            .collect();
        for (i, rec) in rd.records().enumerate() {
            let rec = rec.map_err(|e| BridgeError::Input(format!("{}: {e}", path.display())))?;
            let row: Row = names
                .iter()
                .cloned()
                .zip(rec.iter().map(|s| s.trim().to_string()))
                .collect();
            push(
                Fields {
                    row: &row,
                    file: path,
                    line: i + 2,
                }
                .raw()?,
            );
        }
    }
    if rows.is_empty() {
        return Err(BridgeError::Input(format!(
            "{}: no raw samples (record with --record, or export --channel raw)",
            path.display()
        )));
    }
    if let Some(w) = rows
        .windows(2)
        .find(|w| w[1].header.t_sample_ns < w[0].header.t_sample_ns)
    {
        return Err(BridgeError::Input(format!(
            "{}: t_sample_ns goes backwards at seq {} ({} < {})",
            path.display(),
            w[1].header.seq,
            w[1].header.t_sample_ns,
            w[0].header.t_sample_ns
        )));
    }
    Ok(rows)
}
