//! Byte layouts of the payloads, computed from the types themselves, so that the table in
//! `docs/contract.md` (which outside programs implement against) is checked, not trusted.

use crate::*;
use core::mem::{offset_of, size_of};

/// One field of a payload as it lies in shared memory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    /// Element type and count, e.g. `f64[3]`.
    pub ty: &'static str,
    pub offset: usize,
    pub size: usize,
}

/// A payload's name, total size and fields.
#[derive(Debug, Clone)]
pub struct Layout {
    pub type_name: &'static str,
    pub channel: &'static str,
    pub size: usize,
    pub align: usize,
    pub fields: Vec<Field>,
}

macro_rules! fields {
    ($t:ty; $($f:ident : $ty:literal),* $(,)?) => {
        vec![$(Field {
            name: stringify!($f),
            ty: $ty,
            offset: offset_of!($t, $f),
            size: {
                let v = <$t>::default();
                core::mem::size_of_val(&v.$f)
            },
        }),*]
    };
}

fn layout<T: Payload>(fields: Vec<Field>) -> Layout {
    Layout {
        type_name: T::TYPE_NAME,
        channel: T::CHANNEL,
        size: size_of::<T>(),
        align: core::mem::align_of::<T>(),
        fields,
    }
}

/// The header's own fields (offsets relative to the payload start, since it is always first).
pub fn header() -> Vec<Field> {
    fields!(Header; seq: "u64", t_sample_ns: "u64", t_pub_ns: "u64[5]", flags: "u32", pub_count: "u32")
}

/// Every payload's layout, in process-graph order.
pub fn all() -> Vec<Layout> {
    vec![
        layout::<RawSample>(fields!(RawSample;
            header: "Header", accel_v: "f64[6]", mag_v: "f64[3]", temp_v: "f64",
            tracker_tip_pos_m: "f64[3]", tracker_handle_pos_m: "f64[3]",
            tracker_handle_quat: "f64[4]", tracker_valid: "u32", gyro_valid: "u32",
            gyro_rad_s: "f64[3]")),
        layout::<CalibratedSample>(fields!(CalibratedSample;
            header: "Header", accel_mps2: "f64[6]", mag_ut: "f64[3]", temp_c: "f64",
            tip_pos_m: "f64[3]", handle_pos_m: "f64[3]", handle_quat: "f64[4]",
            valid_mask: "u32", reserved: "u32", gyro_rad_s: "f64[3]")),
        layout::<StateSample>(fields!(StateSample;
            header: "Header", tip_pos_m: "f64[3]", tip_vel_mps: "f64[3]", tip_acc_mps2: "f64[3]",
            null_tip_pos_m: "f64[3]", null_tip_vel_mps: "f64[3]", null_tip_acc_mps2: "f64[3]",
            handle_pos_m: "f64[3]", handle_quat: "f64[4]", handle_rate_rad_s: "f64[3]",
            imu_quat: "f64[4]", imu_rate_rad_s: "f64[3]", imu_tip_disp_m: "f64[3]",
            imu_seq: "u64")),
        layout::<IntentSample>(fields!(IntentSample;
            header: "Header", intent_pos_m: "f64[3]", tremor_m: "f64[3]", tremor_pred_m: "f64[3]",
            freq_hz: "f64[3]", amp_m: "f64[3]", prediction_horizon_ns: "u64")),
        layout::<CommandSample>(fields!(CommandSample;
            header: "Header", piezo_v: "f64[3]", tip_offset_m: "f64[3]")),
        layout::<TruthSample>(fields!(TruthSample;
            header: "Header", tip_pos_m: "f64[3]", null_tip_pos_m: "f64[3]",
            intent_pos_m: "f64[3]", tremor_m: "f64[3]", handle_pos_m: "f64[3]",
            handle_quat: "f64[4]", piezo_ext_m: "f64[3]", command_pid: "u32",
            motion_limited: "u32")),
        layout::<HealthSample>(fields!(HealthSample;
            header: "Header", pid: "u32", state: "u32", processed: "u64", flagged: "u64",
            last_seq: "u64", foreign_rejected: "u64", stale_refused: "u64",
            motion_limited: "u64")),
    ]
}

fn table(out: &mut String, fields: &[Field]) {
    out.push_str("| offset | size | field | type |\n|---:|---:|---|---|\n");
    for f in fields {
        out.push_str(&format!(
            "| {} | {} | `{}` | {} |\n",
            f.offset, f.size, f.name, f.ty
        ));
    }
}

/// The layout section of `docs/contract.md`, exactly as it must appear there.
pub fn markdown() -> String {
    let mut out = String::from(
        "All integers and floats are little-endian native (x86_64, aarch64); `f64` is IEEE 754 \
         binary64. Offsets are bytes from the start of the payload.\n\n### Header (first 64 bytes of every payload)\n\n",
    );
    table(&mut out, &header());
    for l in all() {
        out.push_str(&format!(
            "\n### `{}` — channel `{}`, {} bytes, align {}\n\n",
            l.type_name, l.channel, l.size, l.align
        ));
        table(&mut out, &l.fields);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_implicit_padding() {
        for l in all() {
            let mut end = 0;
            for f in &l.fields {
                assert_eq!(f.offset, end, "{}: gap before {}", l.type_name, f.name);
                end = f.offset + f.size;
            }
            assert_eq!(end, l.size, "{}: tail padding", l.type_name);
        }
        assert_eq!(size_of::<Header>(), 64);
    }

    #[test]
    fn layout_doc_matches_code() {
        let doc = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../docs/contract.md"
        ))
        .expect("docs/contract.md is missing");
        assert!(
            doc.contains(&markdown()),
            "docs/contract.md is out of date: regenerate with `steadytip contract --markdown`"
        );
    }
}
