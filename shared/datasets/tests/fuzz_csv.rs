//! Fuzz the dataset readers (M2S2 `m2s2::parse`/`read`, piezo `piezo::parse`/`read`, the
//! header-row CSV `mpu6050::read_csv_table` with its MPU6050/HMC5883L readers, and
//! `repoimu::read_repoimu`): random text, missing or extra columns, NaN/inf, huge numbers,
//! empty files, random bytes → `Ok` or a `DataError` with a non-empty message naming the file,
//! never a panic.

use proptest::prelude::*;
use std::path::Path;
use steadytip_datasets::{m2s2, mpu6050, piezo, repoimu, DataError};

/// One field: numbers of every kind, NaN/inf spellings, junk.
fn field() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => any::<f64>().prop_map(|v| format!("{v}")),
        2 => (-1e3..1e3f64).prop_map(|v| format!("{v:.4}")),
        1 => any::<i64>().prop_map(|v| v.to_string()),
        2 => prop::sample::select(&[
            "nan", "NaN", "inf", "-inf", "infinity", "1e309", "-1e309", "1e-400", "", " ", "-",
            "+", ".", "e5", "0x10", "1,5", "\"1\"", "\"", "1e300", "-0", "t_s", "Time (s)",
        ][..]).prop_map(str::to_string),
        1 => "[ -~]{0,8}",
    ]
}

fn row(sep: &'static str) -> impl Strategy<Value = String> {
    prop::collection::vec(field(), 0..16).prop_map(move |f| f.join(sep))
}

/// A file: an optional plausible header, then rows with a random number of fields.
fn text(sep: &'static str, headers: &'static [&'static str]) -> impl Strategy<Value = String> {
    (
        prop::sample::select(headers),
        prop::collection::vec(row(sep), 0..12),
        prop::sample::select(&["\n", "\r\n", "\r"][..]),
    )
        .prop_map(|(h, rows, nl)| {
            let mut out = h.to_string();
            for r in rows {
                out.push_str(nl);
                out.push_str(&r);
            }
            out
        })
}

const MPU_HEADERS: &[&str] = &[
    "t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps,temp_C",
    "t_s,mx_gauss,my_gauss,mz_gauss",
    "t_s,ax_g,ay_g",
    "",
    ",,,",
    "a",
];

const REPO_HEADERS: &[&str] = &[
    "Time (s);Vicon;;;;Acc;;;Gyro;;;Mag;;\n;w;x;y;z;x;y;z;x;y;z;x;y;z",
    "Time (s)",
    "Time",
    "",
    "x;y",
];

const PLAIN: &[&str] = &["", "0,1,2,3", "0 0 0 0 0 0 0", "index,x,y,z"];

fn check<T>(r: Result<T, DataError>, path: &Path) {
    if let Err(e) = r {
        let msg = e.to_string();
        assert!(!msg.trim().is_empty());
        assert!(
            msg.contains(&*path.to_string_lossy()),
            "error does not name the file: {msg}"
        );
    }
}

fn with_file(bytes: &[u8], f: impl FnOnce(&Path)) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("data.csv");
    std::fs::write(&p, bytes).unwrap();
    f(&p);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn m2s2_never_panics(t in prop_oneof![text(",", PLAIN), text(" , ", PLAIN), "\\PC{0,200}"]) {
        let p = Path::new("m2s2.csv");
        let r = m2s2::parse(p, &t);
        if let Ok(rec) = &r {
            // The accessors of a parsed recording must be safe too.
            assert!(!rec.is_empty());
            let _ = rec.first_jump(1.0);
            let _ = rec.first_jump(f64::NAN);
            for axis in 0..3 {
                assert_eq!(rec.axis_um(axis).len(), rec.len());
            }
            assert!(rec.pos_mm.iter().flatten().all(|v| v.is_finite()));
            let _ = rec.clone().trimmed();
        }
        check(r, p);
    }

    #[test]
    fn piezo_never_panics(
        t in prop_oneof![text(" ", PLAIN), text("\t", PLAIN), "\\PC{0,200}"],
        window in 0usize..40,
    ) {
        let p = Path::new("piezo.dat");
        let r = piezo::parse(&t, p);
        if let Ok(rec) = &r {
            assert!(rec.drive_v.iter().chain(&rec.disp_um).all(|v| v.is_finite()));
            let _ = rec.linear_map();
            let _ = rec.segments(window);
        }
        check(r, p);
    }

    #[test]
    fn csv_tables_never_panic(
        bytes in prop_oneof![
            text(",", MPU_HEADERS).prop_map(String::into_bytes),
            text(";", MPU_HEADERS).prop_map(String::into_bytes),
            prop::collection::vec(any::<u8>(), 0..200),
            // gzip magic followed by garbage: a broken compressed file.
            prop::collection::vec(any::<u8>(), 0..64).prop_map(|b| [&[0x1f, 0x8b][..], &b].concat()),
        ],
        delim in prop::sample::select(&[b',', b';', b'\t', b' ', b'"', 0u8][..]),
    ) {
        with_file(&bytes, |p| {
            let r = mpu6050::read_csv_table(p, delim);
            if let Ok(t) = &r {
                assert_eq!(t.columns.len(), t.headers.len());
                assert!(t.columns.iter().all(|c| c.len() == t.rows()));
                check(t.column("no such column"), p);
            }
            check(r, p);
            check(mpu6050::read_mpu6050(p), p);
            check(mpu6050::read_hmc5883l(p), p);
        });
    }

    #[test]
    fn repoimu_never_panics(
        bytes in prop_oneof![
            text(";", REPO_HEADERS).prop_map(String::into_bytes),
            prop::collection::vec(any::<u8>(), 0..200),
        ],
    ) {
        with_file(&bytes, |p| check(repoimu::read_repoimu(p), p));
    }

    #[test]
    fn files_of_random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        with_file(&bytes, |p| {
            check(m2s2::read(p), p);
            check(piezo::read(p), p);
        });
    }
}

#[test]
fn empty_and_missing_files_are_clear_errors() {
    with_file(b"", |p| {
        assert!(m2s2::read(p).is_err());
        assert!(piezo::read(p).is_err());
        assert!(mpu6050::read_csv_table(p, b',').is_err());
        check(repoimu::read_repoimu(p), p);
    });
    let p = Path::new("/nonexistent/x.csv");
    assert!(m2s2::read(p).is_err());
    assert!(mpu6050::read_mpu6050(p).is_err());
    assert!(repoimu::read_repoimu(p).is_err());
}
