//! The shared M2S2 recordings read, and trim where the data README says they end.

use std::path::Path;
use steadytip_datasets::m2s2;

#[test]
fn shared_files_trim_at_their_tracking_artefact() {
    let dir = m2s2::find_shared_dir(Path::new(env!("CARGO_MANIFEST_DIR")))
        .expect("the shared data folder ../shared/data/tremor-m2s2");
    let files = m2s2::csv_files(&dir).unwrap();
    assert_eq!(files.len(), 8, "{files:?}");
    for f in files {
        let r = m2s2::read(&f).unwrap();
        let n = r.first_jump(m2s2::TRIM_STEP_MM);
        // README: the jump is near sample 5000 (pointing) or 7500 (tracing) and then the
        // tail is frozen; in any case it is well inside the file.
        assert!(
            n > 4000 && n < r.len(),
            "{}: jump at {n} of {}",
            f.display(),
            r.len()
        );
        let t = r.trimmed();
        let steps = t
            .pos_mm
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).abs())
            .fold(0.0, f64::max);
        assert!(steps <= m2s2::TRIM_STEP_MM, "{steps}");
    }
}
