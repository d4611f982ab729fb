//! Helpers shared by the integration tests.
#![allow(dead_code)]

use serde::de::DeserializeOwned;
use serde_json::Value;
use steadytip_contract::Payload;

/// splitmix64: a tiny deterministic generator, enough for test data.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A finite f64, often one of the awkward ones for text round trips.
    pub fn tricky_f64(&mut self) -> f64 {
        const SPECIAL: [f64; 16] = [
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324, // smallest subnormal
            -5e-324,
            2.225_073_858_507_201e-308, // largest subnormal
            f64::MAX,
            f64::MIN,
            f64::EPSILON,
            0.1,
            1.0 / 3.0,
            std::f64::consts::PI,
            9_007_199_254_740_993.0,
            1e-300,
            123_456.789e10,
        ];
        loop {
            let r = self.next_u64();
            let v = match r % 4 {
                0 => SPECIAL[(r >> 8) as usize % SPECIAL.len()],
                // Any bit pattern: covers subnormals and all exponents.
                1 => f64::from_bits(self.next_u64()),
                // Realistic magnitudes (volts, metres).
                2 => (self.next_u64() as f64 / u64::MAX as f64 - 0.5) * 10.0,
                _ => (self.next_u64() as f64 / u64::MAX as f64 - 0.5) * 1e-3,
            };
            if v.is_finite() {
                return v;
            }
        }
    }
}

/// The raw bytes of a payload. Payloads are `#[repr(C)]`, `Copy` and free of padding (the
/// contract's layout test), so equal bytes mean bit-for-bit equal values.
pub fn bytes_of<T: Payload>(x: &T) -> Vec<u8> {
    // SAFETY: T is Copy, repr(C) and has no padding; reading its bytes is defined.
    unsafe { std::slice::from_raw_parts(x as *const T as *const u8, std::mem::size_of::<T>()) }
        .to_vec()
}

/// A payload with every field set from `rng`: floats tricky, integers over their whole range.
/// Works on the JSON form so that it needs no per-type code; u32 fields are told from u64 ones
/// by trying a value that only fits u64.
pub fn random_payload<T: Payload + DeserializeOwned>(rng: &mut Rng) -> T {
    let template = serde_json::to_value(T::default()).unwrap();
    let mut int_paths = Vec::new();
    collect_ints(&template, &mut Vec::new(), &mut int_paths);
    let mut is_u32 = Vec::new();
    for path in &int_paths {
        let mut probe = template.clone();
        *at(&mut probe, path) = Value::from(u64::MAX);
        is_u32.push(serde_json::from_value::<T>(probe).is_err());
    }
    let mut v = template.clone();
    fill_floats(&mut v, rng);
    for (path, small) in int_paths.iter().zip(&is_u32) {
        let n = rng.next_u64();
        *at(&mut v, path) = Value::from(if *small { n >> 32 } else { n });
    }
    serde_json::from_value(v).unwrap()
}

enum Step {
    Key(String),
    Index(usize),
}

fn collect_ints(v: &Value, path: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
    match v {
        Value::Number(n) if n.is_u64() => out.push(
            path.iter()
                .map(|s| match s {
                    Step::Key(k) => Step::Key(k.clone()),
                    Step::Index(i) => Step::Index(*i),
                })
                .collect(),
        ),
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                path.push(Step::Index(i));
                collect_ints(x, path, out);
                path.pop();
            }
        }
        Value::Object(o) => {
            for (k, x) in o {
                path.push(Step::Key(k.clone()));
                collect_ints(x, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

fn at<'a>(v: &'a mut Value, path: &[Step]) -> &'a mut Value {
    path.iter().fold(v, |v, s| match s {
        Step::Key(k) => &mut v[k.as_str()],
        Step::Index(i) => &mut v[*i],
    })
}

fn fill_floats(v: &mut Value, rng: &mut Rng) {
    match v {
        Value::Number(n) if n.is_f64() => *v = Value::from(rng.tricky_f64()),
        Value::Array(a) => a.iter_mut().for_each(|x| fill_floats(x, rng)),
        Value::Object(o) => o.values_mut().for_each(|x| fill_floats(x, rng)),
        _ => {}
    }
}
