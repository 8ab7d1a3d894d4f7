//! Inputs from seeds: input `i` of a run is a function of the run's seed and `i` alone,
//! so a supervisor can rebuild the input a worker died on from its index.

use godeform_core::rng::Rng;

/// The largest input made (bytes); longer results are cut.
pub const MAX_INPUT: usize = 1 << 20;

/// Numbers as text that break parsers: signs, limits of every integer width and just
/// past them, float overflow and underflow, NaN and infinities.
const HOSTILE_NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1",
    "-0",
    "255",
    "256",
    "65535",
    "65536",
    "2147483647",
    "2147483648",
    "-2147483649",
    "4294967295",
    "4294967296",
    "1000000000",
    "9223372036854775807",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999999",
    "1e39",
    "1e309",
    "-1e309",
    "1e-45",
    "3.4e38",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "0.5",
];

/// Integers that mark sizes and counts at their limits, written over binary fields.
const HOSTILE_INTEGERS: &[u64] = &[
    0,
    1,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0x8000,
    0xffff,
    0x1_0000,
    0x4000_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    1 << 32,
    1 << 40,
    i64::MAX as u64,
    u64::MAX,
];

/// Input `i` of the run `run_seed` over `seeds` (which must not be empty): the seeds
/// themselves first, unchanged, then each a seed with one to eight stacked mutations.
/// `tokens` are words of the target's format, inserted by one of the mutations.
pub fn input(seeds: &[Vec<u8>], tokens: &[&str], run_seed: u64, i: u64) -> Vec<u8> {
    if let Some(seed) = usize::try_from(i).ok().and_then(|i| seeds.get(i)) {
        return seed.clone();
    }
    let mut rng = Rng::new(run_seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut data = seeds[pick(&mut rng, seeds.len())].clone();
    let count = if rng.below(5) == 0 {
        1 + rng.below(8)
    } else {
        1 + rng.below(3)
    };
    for _ in 0..count {
        mutate_once(&mut data, seeds, tokens, &mut rng);
    }
    data.truncate(MAX_INPUT);
    data
}

/// Uniform in `0..n` (n > 0).
fn pick(rng: &mut Rng, n: usize) -> usize {
    rng.below(n as u64) as usize
}

/// A position in `0..=len`.
fn position(rng: &mut Rng, len: usize) -> usize {
    pick(rng, len + 1)
}

fn mutate_once(data: &mut Vec<u8>, seeds: &[Vec<u8>], tokens: &[&str], rng: &mut Rng) {
    match rng.below(10) {
        // A flipped bit.
        0 if !data.is_empty() => {
            let at = pick(rng, data.len());
            data[at] ^= 1 << rng.below(8);
        }
        // A byte at a limit.
        1 if !data.is_empty() => {
            let at = pick(rng, data.len());
            data[at] = [0, 1, 0x7f, 0x80, 0xff][pick(rng, 5)];
        }
        // A binary field (2, 4 or 8 bytes, either byte order) set to a hostile integer.
        2 => {
            let width = [2, 4, 8][pick(rng, 3)];
            if data.len() >= width {
                let at = pick(rng, data.len() - width + 1);
                let value = HOSTILE_INTEGERS[pick(rng, HOSTILE_INTEGERS.len())];
                let bytes = if rng.below(2) == 0 {
                    value.to_le_bytes()
                } else {
                    value.to_be_bytes()
                };
                let field = if rng.below(2) == 0 {
                    &bytes[..width]
                } else {
                    &bytes[8 - width..]
                };
                data[at..at + width].copy_from_slice(field);
            }
        }
        // Truncation.
        3 => {
            let at = position(rng, data.len());
            data.truncate(at);
        }
        // A deleted run of up to 64 bytes.
        4 if !data.is_empty() => {
            let at = pick(rng, data.len());
            let end = (at + 1 + pick(rng, 64)).min(data.len());
            data.drain(at..end);
        }
        // A run of up to 256 bytes repeated up to 16 times elsewhere: longer lists.
        5 if !data.is_empty() => {
            let at = pick(rng, data.len());
            let end = (at + 1 + pick(rng, 256)).min(data.len());
            let chunk = data[at..end].to_vec();
            let to = position(rng, data.len());
            let copies = 1 + pick(rng, 16);
            let repeated: Vec<u8> = chunk
                .iter()
                .copied()
                .cycle()
                .take(chunk.len() * copies)
                .collect();
            data.splice(to..to, repeated);
        }
        // Spliced with another seed: this one's head, the other's tail.
        6 => {
            let other = &seeds[pick(rng, seeds.len())];
            let at = position(rng, data.len());
            let from = position(rng, other.len());
            data.truncate(at);
            data.extend_from_slice(&other[from..]);
        }
        // A number in the text replaced by a hostile one.
        7 => {
            let runs = digit_runs(data);
            if runs.is_empty() {
                return;
            }
            let (start, end) = runs[pick(rng, runs.len())];
            let number = HOSTILE_NUMBERS[pick(rng, HOSTILE_NUMBERS.len())];
            data.splice(start..end, number.bytes());
        }
        // A word of the format inserted.
        8 if !tokens.is_empty() => {
            let token = tokens[pick(rng, tokens.len())];
            let at = position(rng, data.len());
            data.splice(at..at, token.bytes());
        }
        // Random bytes inserted.
        _ => {
            let at = position(rng, data.len());
            let n = 1 + pick(rng, 16);
            let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
            data.splice(at..at, bytes);
        }
    }
}

/// The `(start, end)` byte ranges of the decimal digit runs in `data` (at most the
/// first 4096, which is plenty for picking one).
fn digit_runs(data: &[u8]) -> Vec<(usize, usize)> {
    let mut runs = Vec::new();
    let mut start = None;
    for (i, b) in data.iter().enumerate() {
        match (b.is_ascii_digit(), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                runs.push((s, i));
                start = None;
                if runs.len() == 4096 {
                    return runs;
                }
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        runs.push((s, data.len()));
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_are_a_function_of_the_seed_and_index_and_differ_from_the_seeds() {
        let seeds = vec![
            b"ply\nformat ascii 1.0\nelement vertex 3\n".to_vec(),
            vec![0u8; 64],
        ];
        assert_eq!(input(&seeds, &[], 7, 0), seeds[0]);
        assert_eq!(input(&seeds, &[], 7, 1), seeds[1]);
        let changed = (2..200)
            .filter(|&i| {
                let a = input(&seeds, &["end_header"], 7, i);
                assert_eq!(a, input(&seeds, &["end_header"], 7, i));
                !seeds.contains(&a)
            })
            .count();
        assert!(changed > 150, "only {changed} of 198 inputs were mutated");
        let other: Vec<_> = (2..50).map(|i| input(&seeds, &[], 8, i)).collect();
        let same: Vec<_> = (2..50).map(|i| input(&seeds, &[], 7, i)).collect();
        assert_ne!(other, same, "the run seed changes the inputs");
    }

    #[test]
    fn digit_runs_are_found_whole() {
        assert_eq!(
            digit_runs(b"v 12 3.5 x9"),
            vec![(2, 4), (5, 6), (7, 8), (10, 11)]
        );
        assert!(digit_runs(b"no digits").is_empty());
    }
}
