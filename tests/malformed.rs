//! Hostile input for every reader of outside bytes: the dataset folder, the GPS/INS
//! byte stream, calibration documents, saved states, the daemon's TOML configuration,
//! KITTI / EuRoC recordings and PGM images.
//!
//! Each parser gets valid input (made by the crate's own writers and simulator, or
//! sentences as receivers send them) and deterministic damage from a fixed-seed
//! xorshift generator: truncation, bit flips, random bytes, NaN / infinities / huge or
//! negative numbers, empty fields, extra separators, non-UTF-8 bytes, very long lines,
//! wrong checksums, duplicated, dropped and swapped lines. Every case runs under
//! `catch_unwind`; a test fails listing the inputs that panicked, and the inputs that were
//! accepted although they must not be (a truncated file read as valid, a wrong checksum
//! decoded, an error pointing at the wrong file or line).

mod common;
use common::TempDir;
use srecal::calibrator::DriftConfig;
use srecal::capture::dataset::{DatasetSource, Side as DsSide, write_image};
use srecal::capture::synthetic::Pacing;
use srecal::capture::{CaptureError, FrameBuf, FrameSource, pgm};
use srecal::dataset::Dataset;
use srecal::document::{CalibrationValues, Document, DriftDoc};
use srecal::estimator::Mode;
use srecal::export::{Format, export};
use srecal::gnss::{Decoder, Record, Summary, novatel_crc32};
use srecal::offline::{PriorSigmas, config, nominal_calibration, run_from, system_inputs};
use srecal::persist::{self, LoadError, Saved};
use srecal::sim::{SimOptions, simulate};
use srecal::sync::{Assembler, ClockModel, Marks, NavWindow, Timeline};
use srecal::system::{ErrorModel, GpsInsTrack};
use std::cell::{Cell, RefCell};
use std::ops::ControlFlow;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::Once;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

// ------------------------------------------------------------------------------------
// Harness: a fixed-seed generator, the damage it does, and panics caught and listed.

/// xorshift64 (Marsaglia): small, fixed, the same on every machine.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.0 = x;
        x
    }
    /// Uniform in 0..n (0 when n is 0).
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
    fn pick<'a, T>(&mut self, xs: &'a [T]) -> &'a T {
        &xs[self.below(xs.len())]
    }
}

/// What replaces or is inserted into a field: not-numbers, overflowing and boundary
/// numbers, empty fields and extra separators, quotes, line ends, control bytes and
/// non-UTF-8 sequences (a lone continuation byte, a cut 2-byte character, a UTF-16
/// surrogate, a BOM).
const TOKENS: &[&[u8]] = &[
    b"NaN",
    b"nan",
    b"-nan",
    b"inf",
    b"-inf",
    b"+inf",
    b"Infinity",
    b"1e309",
    b"-1e309",
    b"1e308",
    b"-1.7976931348623157e308",
    b"4.9e-324",
    b"1e-400",
    b"0",
    b"-0",
    b"-0.0",
    b"-1",
    b"+1",
    b"2147483648",
    b"4294967295",
    b"4294967296",
    b"9223372036854775808",
    b"18446744073709551616",
    b"123456789012345678901234567890",
    b"0.",
    b".5",
    b"1e",
    b"e5",
    b"--1",
    b"0x1F",
    b"1_000",
    b"",
    b" ",
    b",",
    b",,,",
    b";",
    b"*",
    b"\"",
    b"'",
    b"\\",
    b"\n",
    b"\r\n",
    b"\r",
    b"\t",
    b"\0",
    b"\x7f",
    b"\xff",
    b"\x80",
    b"\xc3",
    b"\xc3\xa9",
    b"\xe2\x82\xac",
    b"\xed\xa0\x80",
    b"\xef\xbb\xbf",
    b"[",
    b"]",
    b"{",
    b"}",
    b"=",
    b"#",
    b"$",
    b"%",
    b"!",
    b"true",
    b"null",
];

/// Positions of the maximal runs that look like numbers (`[0-9.eE+-]` with a digit).
fn number_runs(b: &[u8]) -> Vec<(usize, usize)> {
    let is = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'e' | b'E' | b'+' | b'-');
    let mut runs = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if is(b[i]) {
            let s = i;
            while i < b.len() && is(b[i]) {
                i += 1;
            }
            if b[s..i].iter().any(u8::is_ascii_digit) {
                runs.push((s, i));
            }
        } else {
            i += 1;
        }
    }
    runs
}

/// Byte ranges of the lines (without their '\n').
fn line_spans(b: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut s = 0;
    for (i, &c) in b.iter().enumerate() {
        if c == b'\n' {
            spans.push((s, i));
            s = i + 1;
        }
    }
    if s < b.len() {
        spans.push((s, b.len()));
    }
    spans
}

/// One random piece of damage to `b`: its description and the damaged bytes.
fn mutate_once(b: &[u8], rng: &mut Rng) -> (String, Vec<u8>) {
    let mut v = b.to_vec();
    let at = rng.below(v.len() + 1);
    match rng.below(11) {
        0 => {
            v.truncate(at);
            (format!("truncated at byte {at}"), v)
        }
        1 if !v.is_empty() => {
            let i = rng.below(v.len());
            let bit = 1u8 << rng.below(8);
            v[i] ^= bit;
            (format!("byte {i} xor {bit:#04x}"), v)
        }
        2 if !v.is_empty() => {
            let i = rng.below(v.len());
            v[i] = rng.next() as u8;
            (format!("byte {i} = {:#04x}", v[i]), v)
        }
        3 => {
            let t = *rng.pick(TOKENS);
            v.splice(at..at, t.iter().copied());
            (
                format!("inserted {:?} at {at}", t.escape_ascii().to_string()),
                v,
            )
        }
        4 | 5 => {
            let runs = number_runs(&v);
            if runs.is_empty() {
                return mutate_once(b, rng);
            }
            let (s, e) = *rng.pick(&runs);
            let t = *rng.pick(TOKENS);
            let old = String::from_utf8_lossy(&v[s..e]).into_owned();
            v.splice(s..e, t.iter().copied());
            (
                format!(
                    "number {old:?} at {s} replaced by {:?}",
                    t.escape_ascii().to_string()
                ),
                v,
            )
        }
        6 => {
            let n = 1 + rng.below(16);
            let end = (at + n).min(v.len());
            v.drain(at..end);
            (format!("bytes {at}..{end} deleted"), v)
        }
        7 | 8 => {
            let lines = line_spans(&v);
            if lines.len() < 2 {
                return mutate_once(b, rng);
            }
            let (i, j) = (rng.below(lines.len()), rng.below(lines.len()));
            let line = |k: usize| v[lines[k].0..lines[k].1].to_vec();
            let mut out: Vec<Vec<u8>> = (0..lines.len()).map(line).collect();
            let what = match rng.below(3) {
                0 => {
                    out.insert(i, line(i));
                    format!("line {} duplicated", i + 1)
                }
                1 => {
                    out.remove(i);
                    format!("line {} deleted", i + 1)
                }
                _ => {
                    out.swap(i, j);
                    format!("lines {} and {} swapped", i + 1, j + 1)
                }
            };
            let mut joined = out.join(&b'\n');
            if v.ends_with(b"\n") {
                joined.push(b'\n');
            }
            (what, joined)
        }
        9 => {
            // a very long field or line: 100 000 digits, or letters
            let c = if rng.below(2) == 0 { b'9' } else { b'x' };
            v.splice(at..at, std::iter::repeat_n(c, 100_000));
            (format!("100000 × {:?} inserted at {at}", c as char), v)
        }
        _ => {
            // stacked damage
            let n = 2 + rng.below(3);
            let mut what = Vec::new();
            for _ in 0..n {
                let (w, next) = mutate_once(&v, rng);
                what.push(w);
                v = next;
            }
            (what.join(", then "), v)
        }
    }
}

/// `n` damaged copies of `b`, reproducible from `seed`.
fn mutations(b: &[u8], seed: u64, n: usize) -> Vec<(String, Vec<u8>)> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| mutate_once(b, &mut rng)).collect()
}

/// Truncation offsets: all of them for short inputs, else `n` spread over the input
/// (random, plus the first and last bytes).
fn cut_points(len: usize, n: usize, seed: u64) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    let mut rng = Rng::new(seed);
    let mut cuts: Vec<usize> = (0..16).chain(len - 16..len).collect();
    cuts.extend((0..n - 32).map(|_| rng.below(len)));
    cuts.sort_unstable();
    cuts.dedup();
    cuts
}

thread_local! {
    static GUARDED: Cell<bool> = const { Cell::new(false) };
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Panics outside [`guarded`] (in threads a parser started, say).
static UNGUARDED_PANICS: AtomicUsize = AtomicUsize::new(0);

fn install_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if GUARDED.with(Cell::get) {
                // kept for the report, not printed: a case may panic thousands of times
                let at = info
                    .location()
                    .map(|l| format!(" at {l}"))
                    .unwrap_or_default();
                let msg = info
                    .payload()
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| info.payload().downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                LAST_PANIC.with(|p| *p.borrow_mut() = Some(format!("{msg}{at}")));
            } else {
                UNGUARDED_PANICS.fetch_add(1, Ordering::Relaxed);
                default(info);
            }
        }));
    });
}

/// Runs `f`, turning a panic into `Err(message and location)`.
fn guarded<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    install_hook();
    GUARDED.with(|g| g.set(true));
    let r = catch_unwind(AssertUnwindSafe(f));
    GUARDED.with(|g| g.set(false));
    r.map_err(|_| {
        LAST_PANIC
            .with(|p| p.borrow_mut().take())
            .unwrap_or_default()
    })
}

/// A short, printable view of an input for the failure list.
fn preview(b: &[u8]) -> String {
    let s = b.escape_ascii().to_string();
    if s.len() <= 160 {
        s
    } else {
        format!("{}…[{} bytes]…{}", &s[..100], b.len(), &s[s.len() - 40..])
    }
}

/// What a parser did wrong, per input.
#[derive(Default)]
struct Findings {
    cases: usize,
    panics: Vec<String>,
    wrong: Vec<String>,
}

impl Findings {
    /// Runs one case: `f` returns `Err(why)` when the parser misread the input.
    fn case(&mut self, what: &str, input: &[u8], f: impl FnOnce() -> Result<(), String>) {
        self.cases += 1;
        match guarded(f) {
            Ok(Ok(())) => {}
            Ok(Err(why)) => self
                .wrong
                .push(format!("{what}: {why}\n    input: {}", preview(input))),
            Err(panic) => self.panics.push(format!(
                "{what}: PANIC {panic}\n    input: {}",
                preview(input)
            )),
        }
    }

    fn assert_clean(&self, parser: &str) {
        eprintln!("{parser}: {} inputs", self.cases);
        let list = |v: &[String]| {
            v.iter()
                .take(25)
                .map(|s| format!("  {s}\n"))
                .collect::<String>()
        };
        assert!(
            self.panics.is_empty() && self.wrong.is_empty(),
            "{parser}: of {} inputs, {} panicked and {} were misread\npanics:\n{}misread:\n{}",
            self.cases,
            self.panics.len(),
            self.wrong.len(),
            list(&self.panics),
            list(&self.wrong)
        );
    }
}

/// A scratch directory of this test process, removed at the end.

fn small_dataset(epochs: usize, points: usize) -> Dataset {
    simulate(&SimOptions {
        epochs,
        points_per_epoch: points,
        ..SimOptions::paper(1)
    })
}

/// `srecal replay` of `path` as fast as it goes: no thread of the pipeline may panic.
fn replay_unpaced(path: &Path) -> Result<(), String> {
    install_hook();
    let before = UNGUARDED_PANICS.load(Ordering::Relaxed);
    let r = srecal::daemon::replay(path, false, false, Box::new(srecal::pipeline::NullSink));
    if UNGUARDED_PANICS.load(Ordering::Relaxed) != before {
        return Err(format!(
            "a pipeline thread panicked (replay: {:?})",
            r.err()
        ));
    }
    Ok(())
}

fn lines_of(b: &[u8]) -> usize {
    b.iter().filter(|&&c| c == b'\n').count() + 1
}

// ------------------------------------------------------------------------------------
// The dataset folder

const DATASET_FILES: [&str; 5] = [
    "dataset.toml",
    "epochs.csv",
    "tracks.csv",
    "gpsins.csv",
    "truth.json",
];

/// Reads the folder; the error must name the damaged file and a line inside it.
fn read_dataset(dir: &Path, file: &str, bytes: &[u8]) -> Result<Result<Dataset, String>, String> {
    match Dataset::read(dir) {
        Ok(ds) => Ok(Ok(ds)),
        // a cut epochs.csv that still reads leaves tracks.csv's rows without their epochs
        Err(e) if file == "epochs.csv" && e.file == "tracks.csv" && e.message.contains(file) => {
            Ok(Err(e.to_string()))
        }
        Err(e) if e.file != file => Err(format!("error names {} ({e})", e.file)),
        Err(e) if e.line.is_some_and(|l| l == 0 || l > lines_of(bytes)) => {
            Err(format!("error line beyond the file ({e})"))
        }
        Err(e) => Ok(Err(e.to_string())),
    }
}

/// For a CSV cut short: the 1-based number of the last line when it is a data line with
/// fewer fields than the header (the reader must then refuse the file at that line).
fn short_last_line(text: &[u8]) -> Option<usize> {
    let text = String::from_utf8_lossy(text);
    let lines: Vec<(usize, &str)> = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
        .collect();
    let (&(_, header), rest) = lines.split_first()?;
    let &(n, last) = rest.last()?;
    (last.split(',').count() < header.split(',').count()).then_some(n)
}

#[test]
fn dataset_folder_never_panics_and_refuses_truncated_files() {
    let ds = small_dataset(4, 20);
    assert!(!ds.gpsins.is_empty() && ds.truth.is_some());
    let dir = TempDir::new("malformed", "dataset");
    ds.write(&dir.0).unwrap();
    let mut f = Findings::default();
    let mut ran = 0;
    for (k, name) in DATASET_FILES.iter().enumerate() {
        let path = dir.0.join(name);
        let original = std::fs::read(&path).unwrap();
        let json = name.ends_with(".json");
        let csv = name.ends_with(".csv");
        let content_end = original.trim_ascii_end().len();

        for cut in cut_points(original.len(), 600, k as u64) {
            let bytes = &original[..cut];
            std::fs::write(&path, bytes).unwrap();
            f.case(&format!("{name} truncated at byte {cut}"), bytes, || {
                let r = read_dataset(&dir.0, name, bytes)?;
                match (&r, csv.then(|| short_last_line(bytes)).flatten()) {
                    (Ok(_), Some(line)) => {
                        return Err(format!("read as valid though line {line} lacks fields"));
                    }
                    (Err(e), Some(line)) if !e.contains(&format!("line {line}")) => {
                        return Err(format!("error does not name line {line}: {e}"));
                    }
                    _ => {}
                }
                if json && cut < content_end && r.is_ok() {
                    return Err("a cut-short truth.json was read as valid".into());
                }
                if csv && r.is_ok() && cut < content_end && !bytes.ends_with(b"\n") {
                    return Err("a CSV cut inside a line was read as valid".into());
                }
                Ok(())
            });
        }

        let mut ran_here = 0;
        for (what, bytes) in mutations(&original, 100 + k as u64, 500) {
            std::fs::write(&path, &bytes).unwrap();
            f.case(&format!("{name}: {what}"), &bytes, || {
                let ds = match read_dataset(&dir.0, name, &bytes)? {
                    Ok(ds) => ds,
                    Err(_) => return Ok(()),
                };
                // what `srecal calibrate` does next with a folder that reads: it must
                // not panic on the values that got through (huge pixels, odd sizes);
                // the first 60 of each file (a run takes milliseconds)
                if ran_here < 60 {
                    ran_here += 1;
                    ran += 1;
                    let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
                    srecal::offline::calibrate(&ds, nominal_calibration(&ds), cfg, |_| {});
                }
                Ok(())
            });
        }
        std::fs::write(&path, &original).unwrap();
    }
    eprintln!("dataset: {ran} damaged folders calibrated");
    f.assert_clean("dataset folder");
}

/// Datasets that read and then run: non-finite numbers the reader accepts or counts,
/// and finite extremes it lets through.
#[test]
fn dataset_values_that_read_also_calibrate() {
    let ds = small_dataset(4, 20);
    let dir = TempDir::new("malformed", "dataset-values");
    ds.write(&dir.0).unwrap();
    let tracks = std::fs::read_to_string(dir.0.join("tracks.csv")).unwrap();
    let gpsins = std::fs::read_to_string(dir.0.join("gpsins.csv")).unwrap();
    let toml = std::fs::read_to_string(dir.0.join("dataset.toml")).unwrap();
    let extremes = [
        "1e300", "-1e300", "1e-300", "0", "-0", "5e-324", "1e15", "-1e15", "NaN", "inf",
    ];
    let mut f = Findings::default();
    let mut rng = Rng::new(5);
    for round in 0..120 {
        let x = *rng.pick(&extremes);
        // one field of one row, or of every row, of tracks.csv or gpsins.csv
        let (name, text) = if round % 2 == 0 {
            ("tracks.csv", &tracks)
        } else {
            ("gpsins.csv", &gpsins)
        };
        let every = round % 3 == 0;
        let col = rng.below(if name == "tracks.csv" { 8 } else { 12 }) + 1;
        let row = 1 + rng.below(text.lines().count() - 1);
        let damaged: String = text
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i > 0 && (every || i == row) {
                    let mut fields: Vec<&str> = l.split(',').collect();
                    if col < fields.len() {
                        fields[col] = x;
                    }
                    fields.join(",") + "\n"
                } else {
                    l.to_string() + "\n"
                }
            })
            .collect();
        std::fs::write(dir.0.join(name), &damaged).unwrap();
        let what = format!(
            "{name}: column {} of {} = {x}",
            col + 1,
            if every {
                "every row".into()
            } else {
                format!("line {}", row + 1)
            }
        );
        f.case(&what, damaged.as_bytes(), || {
            if let Ok(ds) = Dataset::read(&dir.0) {
                let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
                srecal::offline::calibrate(&ds, nominal_calibration(&ds), cfg, |_| {});
                // and `srecal replay` of it, for one round in ten (a replay takes a tenth of
                // a second, mostly waiting)
                if round % 10 == 0 {
                    replay_unpaced(&dir.0)?;
                }
            }
            Ok(())
        });
        std::fs::write(dir.0.join(name), text).unwrap();
    }
    // dataset.toml numbers at their extremes
    for (i, (s, e)) in number_runs(toml.as_bytes()).into_iter().enumerate() {
        for x in [
            "1e300",
            "1e-300",
            "0",
            "-1",
            "4294967295",
            "9e15",
            "nan",
            "inf",
        ] {
            let damaged = format!("{}{x}{}", &toml[..s], &toml[e..]);
            std::fs::write(dir.0.join("dataset.toml"), &damaged).unwrap();
            f.case(
                &format!("dataset.toml number {i} = {x}"),
                damaged.as_bytes(),
                || {
                    if let Ok(ds) = Dataset::read(&dir.0) {
                        let cfg = config(&ds, Mode::Full, &PriorSigmas::default());
                        srecal::offline::calibrate(&ds, nominal_calibration(&ds), cfg, |_| {});
                    }
                    Ok(())
                },
            );
        }
    }
    f.assert_clean("dataset values through the calibrator");
}

// ------------------------------------------------------------------------------------
// The GPS/INS byte stream

fn nmea(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |x, b| x ^ b);
    format!("${body}*{sum:02X}")
}

fn novatel(start: u8, body: &str) -> String {
    format!(
        "{}{body}*{:08x}",
        start as char,
        novatel_crc32(body.as_bytes())
    )
}

/// (start byte, body) of valid sentences of every type the decoder reads, and of some
/// it only counts.
const SENTENCES: &[(u8, &str)] = &[
    (
        b'$',
        "GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,",
    ),
    (
        b'$',
        "GNGGA,235959.99,5321.6802,S,00630.3372,E,4,12,0.6,1344.995,M,-26.0,M,1.0,0000",
    ),
    (b'$', "GPGGA,,,,,,0,00,99.99,,,,,,"),
    (
        b'$',
        "GNRMC,092751.000,A,5321.6802,N,00630.3372,W,0.02,31.66,280511,,,A",
    ),
    (b'$', "GPRMC,000000.00,V,,,,,,,010180,,,N"),
    (b'$', "GPGLL,5321.6802,N,00630.3372,W,092751.000,A,A"),
    (b'$', "GPGLL,5321.6802,N,00630.3372,W,092751.000,A"),
    (
        b'$',
        "GNGNS,092751.00,5321.6802,N,00630.3372,W,AN,08,1.0,61.7,55.2,,",
    ),
    (b'$', "GNGNS,112257.00,,,,,NNNN,00,99.99,,,,,V"),
    (b'$', "GPZDA,092751.00,28,05,2011,00,00"),
    (b'$', "GPZDA,201530.00,04,07,2002,+05,30"),
    (b'$', "GPGST,092751.00,1.2,0.9,0.8,45.0,0.9,0.8,1.7"),
    (b'$', "GPVTG,31.66,T,,M,0.02,N,0.04,K,A"),
    (b'$', "GPHDT,274.07,T"),
    (
        b'$',
        "PASHR,142509.000,179.885,T,-0.624,0.245,0.1,0.029,0.029,0.502,2,1",
    ),
    (b'$', "PASHR,ARR,1,2,3"),
    (
        b'$',
        "GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00",
    ),
    (b'$', "GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1"),
    (b'$', "GPTXT,01,01,02,u-blox ag - www.u-blox.com"),
    (b'!', "AIVDM,1,1,,B,177KQJ5000G?tO`K>RA1wUbN0TKH,0"),
    (
        b'#',
        "INSPVAA,COM1,0,31.0,FINESTEERING,1264,144088.000,00040000,5615,1541;1264,144088.0,51.1,-114.0,401.1,0.1,0.2,0.3,1.1,-3.4,7.3,INS_SOLUTION_GOOD",
    ),
    (
        b'#',
        "INSPVAXA,COM1,0,73.5,FINESTEERING,1695,309428.000,00000040,4e77,43562;INS_SOLUTION_GOOD,INS_PSRSP,51.1,-114.0,1063.6,-16.9,0.0,0.0,0.0,0.1,0.1,90.0,0.9,0.6,1.4,0.04,0.05,0.05,0.9,0.9,1.0,3,0",
    ),
    (
        b'#',
        "BESTPOSA,ICOM1,0,80.0,FINESTEERING,1957,339804.750,00000800,7145,6938;SOL_COMPUTED,SINGLE,29.4,-98.6,255.7,-26.0,WGS84,2.1,2.2,4.1,\"\",0.000,0.000,8,8,8,0,0,02,00,01",
    ),
    (
        b'#',
        "MARK1TIMEA,COM1,0,77.5,FINESTEERING,1358,422621.000,00000000,292e,2214;1358,422621.0000005,-1.3e-08,7.8e-08,-14.0,VALID",
    ),
    (
        b'#',
        "MARK2PVAA,COM1,0,77.5,FINESTEERING,1358,422621.000,00000000,292e,2214;1358,422621.0000005,51.1,-114.0,401.1,0.1,0.2,0.3,1.1,-3.4,7.3,INS_SOLUTION_GOOD",
    ),
    (
        b'%',
        "INSPVASA,2083,374524.200;2083,374524.2,31.5,120.3,13.9,13.1,-12.9,0.0,2.0,2.8,316.6,INS_SOLUTION_GOOD",
    ),
    (
        b'#',
        "TIMEA,COM1,0,86.5,FINESTEERING,1337,410010.000,00000000,9924,1984;VALID",
    ),
];

fn framed(start: u8, body: &str) -> String {
    match start {
        b'$' | b'!' => {
            let s = nmea(body);
            if start == b'!' {
                s.replacen('$', "!", 1)
            } else {
                s
            }
        }
        _ => novatel(start, body),
    }
}

/// Awkward field values for sentences that keep their checksum: times and dates at and
/// beyond their limits, signs, fractions longer than anything sends, 130-character fields
/// (over the nmea crate's 102-character sentences and the ZDA/GLL rewrite buffer).
fn field_tokens() -> Vec<String> {
    let mut t: Vec<String> = [
        "",
        "nan",
        "NaN",
        "inf",
        "-inf",
        "1e308",
        "-1e308",
        "1e309",
        "-0",
        "-1",
        "+5",
        ".",
        "0",
        "00",
        "000000",
        "235959",
        "235960",
        "235959.9999999999",
        "240000",
        "246060",
        "2359",
        "23595",
        "9999.99999",
        "0000.0000",
        "9000.0000",
        "18000.0000",
        "99999.999",
        "123456789",
        "000000",
        "010100",
        "311299",
        "290223",
        "290224",
        "320199",
        "001399",
        "1979",
        "2100",
        "65535",
        "65536",
        "+13",
        "-13",
        "+99",
        "99",
        "-99",
        "N",
        "S",
        "E",
        "W",
        "A",
        "V",
        "D",
        "T",
        "M",
        "K",
        "x",
        "4294967296",
        "18446744073709551616",
        "0.0000000001",
        "1.000000000000000000000001",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    t.push("9".repeat(130));
    t.push("1.".to_string() + &"5".repeat(128));
    t
}

/// A sentence whose fields were damaged, with a correct checksum or CRC for the damage.
fn damaged_sentence(start: u8, body: &str, rng: &mut Rng, tokens: &[String]) -> (String, String) {
    let sep = if matches!(start, b'#' | b'%') {
        [',', ';']
    } else {
        [',', ',']
    };
    let mut fields: Vec<String> = body.split(|c| sep.contains(&c)).map(String::from).collect();
    // keep the separators: rebuild from the original positions
    let seps: Vec<char> = body.chars().filter(|c| sep.contains(c)).collect();
    let what;
    match rng.below(6) {
        0..=2 => {
            let n = 1 + rng.below(3);
            let mut w = Vec::new();
            for _ in 0..n {
                let i = 1 + rng.below(fields.len().saturating_sub(1).max(1));
                let i = i.min(fields.len() - 1);
                fields[i] = rng.pick(tokens).clone();
                w.push(format!("field {i} = {:?}", fields[i]));
            }
            what = w.join(", ");
        }
        3 => {
            let i = 1 + rng.below(fields.len());
            let i = i.min(fields.len());
            fields.insert(i, rng.pick(tokens).clone());
            what = format!("field inserted at {i}");
        }
        4 => {
            let keep = 1 + rng.below(fields.len());
            fields.truncate(keep);
            what = format!("only {keep} fields");
        }
        _ => {
            // random printable bytes in the body (the framer passes those)
            let mut b = body.as_bytes().to_vec();
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(b.len());
                // not a start character: those begin a new line
                b[i] = *rng.pick(b" ,.;-+0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZabcxyz~\"'^");
            }
            let s = String::from_utf8(b).unwrap();
            return (
                "printable bytes replaced".into(),
                framed(start, &s.replace('*', "+")),
            );
        }
    }
    let mut s = fields[0].clone();
    for (i, f) in fields.iter().enumerate().skip(1) {
        s.push(*seps.get(i - 1).unwrap_or(&','));
        s.push_str(f);
    }
    (what, framed(start, &s))
}

/// Decodes in one push; the records and the counters.
fn decode_all(bytes: &[u8]) -> (Vec<Record>, Summary) {
    let mut d = Decoder::new();
    let mut out = Vec::new();
    d.push(bytes, |r| out.push(*r));
    d.finish(|r| out.push(*r));
    (out, d.summary())
}

/// A case whose bytes must decode to no record at all (`why` says what it would mean).
fn refused(f: &mut Findings, what: &str, bytes: &[u8], why: &str) {
    f.case(what, bytes, || {
        let (r, sum) = decode_all(bytes);
        check_decoded(&r, &sum)?;
        match r.first() {
            Some(first) => Err(format!("{why}: {first:?}")),
            None => Ok(()),
        }
    });
}

/// Every framed line lands in exactly one counter; every record is finite and in range.
fn check_decoded(records: &[Record], s: &Summary) -> Result<(), String> {
    let landed = s.records
        + s.bad_checksums
        + s.unknown_sentences
        + s.no_fix
        + s.invalid_fields
        + s.malformed;
    if landed != s.lines || records.len() as u64 != s.records {
        return Err(format!("counters do not add up: {s}"));
    }
    for r in records {
        let xs = [
            r.t,
            r.lat_deg,
            r.lon_deg,
            r.h_m,
            r.h_msl_m,
            r.roll_deg,
            r.pitch_deg,
            r.heading_deg,
            r.heave_m,
            r.vel_n_mps,
            r.vel_e_mps,
            r.vel_u_mps,
            r.course_deg,
            r.speed_mps,
            r.sd_n_m,
            r.sd_e_m,
            r.sd_d_m,
            r.sd_roll_deg,
            r.sd_pitch_deg,
            r.sd_heading_deg,
        ];
        if xs.iter().flatten().any(|x| !x.is_finite()) {
            return Err(format!("non-finite field in {r:?}"));
        }
        if r.heading_deg.is_some_and(|h| !(0.0..360.0).contains(&h))
            || r.lat_deg.is_some_and(|x| x.abs() > 90.0)
            || r.lon_deg.is_some_and(|x| x.abs() > 180.0)
        {
            return Err(format!("out-of-range field in {r:?}"));
        }
    }
    Ok(())
}

/// What the synchroniser does with records: time line, marks, clock model, solutions
/// and their interpolation.
fn synchronise(records: &[Record]) {
    let mut timeline = Timeline::default();
    let mut marks = Marks::new(0.01);
    let mut clock = ClockModel::new(Default::default());
    let mut assembler = Assembler::default();
    let mut nav = NavWindow::new(1.0);
    for (i, r) in records.iter().enumerate() {
        let host_ns = 1_000_000_000 + i as u64 * 10_000_000;
        let Some(gps) = timeline.gps_time(r) else {
            continue;
        };
        if r.mark.is_some() && r.source.ends_with("TIMEA") {
            marks.push(gps);
            continue;
        }
        if r.mark.is_none() {
            clock.update(host_ns, gps);
        }
        if let Some(g) = assembler.push(r, gps) {
            nav.push(g);
            let _ = nav.at(g.t - 0.005);
        }
        let _ = marks.lookup(i as u32, clock.to_gps(host_ns));
    }
}

/// Lines of the real captures in ../shared/data (when this checkout has them).
fn capture_lines() -> Vec<(u8, String)> {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    let mut files = Vec::new();
    for sub in ["nmea/gpsd", "nmea/pynmeagps", "novatel"] {
        if let Ok(rd) = std::fs::read_dir(data.join(sub)) {
            files.extend(
                rd.flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_none_or(|x| x != "chk")),
            );
        }
    }
    files.sort();
    let mut lines = Vec::new();
    for p in files {
        let Ok(bytes) = std::fs::read(&p) else {
            continue;
        };
        for l in String::from_utf8_lossy(&bytes).lines() {
            let l = l.trim();
            let Some(star) = l.rfind('*') else { continue };
            if l.len() > 1 && matches!(l.as_bytes()[0], b'$' | b'#' | b'%') && l.is_ascii() {
                lines.push((l.as_bytes()[0], l[1..star].to_string()));
            }
        }
    }
    lines.sort();
    lines.dedup();
    lines
}

#[test]
fn gnss_sentences_cut_short_or_with_wrong_checksums_give_no_record() {
    let mut f = Findings::default();
    for &(start, body) in SENTENCES {
        let s = framed(start, body);
        let (good, sum) = decode_all(format!("{s}\r\n").as_bytes());
        assert!(
            check_decoded(&good, &sum).is_ok() && sum.lines == 1,
            "{s}: {sum}"
        );
        for cut in 0..s.len() {
            let bytes = s.as_bytes()[..cut].to_vec();
            refused(
                &mut f,
                &format!("{s} cut at {cut}"),
                &bytes,
                "a record from a cut sentence",
            );
        }
        // every other checksum, or 64 other CRCs, and the checksum damaged in form
        let star = s.rfind('*').unwrap();
        let (head, hex) = s.split_at(star + 1);
        let mut wrong: Vec<String> = if hex.len() == 2 {
            let v = u8::from_str_radix(hex, 16).unwrap();
            (1..=255u8)
                .map(|k| format!("{head}{:02X}", v ^ k))
                .collect()
        } else {
            let v = u32::from_str_radix(hex, 16).unwrap();
            (0..32)
                .map(|k| format!("{head}{:08x}", v ^ (1 << k)))
                .collect()
        };
        wrong.push(head.to_string());
        wrong.push(format!("{head}{}", &hex[..hex.len() - 1]));
        wrong.push(format!("{head}{hex}0"));
        wrong.push(format!("{head}{}", "G".repeat(hex.len())));
        wrong.push(format!("{head}-{}", &hex[1..]));
        wrong.push(format!("{head}+{}", &hex[1..]));
        wrong.push(s.replacen('*', "", 1));
        for w in wrong {
            let bytes = format!("{w}\r\n").into_bytes();
            refused(
                &mut f,
                &format!("wrong checksum {w}"),
                &bytes,
                "decoded despite its checksum",
            );
        }
    }
    f.assert_clean("GNSS cut sentences and wrong checksums");
}

#[test]
fn gnss_damaged_fields_behind_valid_checksums_never_panic() {
    let tokens = field_tokens();
    let mut templates: Vec<(u8, String)> =
        SENTENCES.iter().map(|&(s, b)| (s, b.to_string())).collect();
    let captured = capture_lines();
    let mut rng = Rng::new(11);
    // a fixed sample of the real captures' lines
    for _ in 0..400.min(captured.len()) {
        templates.push(rng.pick(&captured).clone());
    }
    let mut f = Findings::default();
    let mut stream = Vec::new();
    let mut kept = 0;
    for round in 0..30_000 {
        let (start, body) = &templates[round % templates.len()];
        let (what, line) = damaged_sentence(*start, body, &mut rng, &tokens);
        let bytes = format!("{line}\r\n").into_bytes();
        f.case(&format!("{what}: {line}"), &bytes, || {
            let (r, sum) = decode_all(&bytes);
            check_decoded(&r, &sum)?;
            if sum.bad_checksums != 0 {
                return Err(format!("checksum refused though recomputed: {sum}"));
            }
            kept += r.len();
            synchronise(&r);
            Ok(())
        });
        if round % 8 == 0 && stream.len() < 400_000 {
            stream.extend_from_slice(&bytes);
        }
    }
    assert!(
        kept > 1000,
        "only {kept} records: the damage is too heavy to reach the parsers"
    );

    // the damaged sentences as one stream, then byte-level damage to it: one push or
    // chunks of any size give the same records
    let mut rng = Rng::new(12);
    for (what, bytes) in mutations(&stream, 13, 60) {
        f.case(&format!("stream: {what}"), &bytes, || {
            let (records, sum) = decode_all(&bytes);
            check_decoded(&records, &sum)?;
            synchronise(&records);
            let mut d = Decoder::new();
            let mut chunked = Vec::new();
            let mut rest = &bytes[..];
            while !rest.is_empty() {
                let n = (1 + rng.below(300)).min(rest.len());
                d.push(&rest[..n], |r| chunked.push(*r));
                rest = &rest[n..];
            }
            d.finish(|r| chunked.push(*r));
            if (chunked, d.summary()) != (records, sum) {
                return Err("chunked decoding differs from one push".into());
            }
            // and the JSON Lines writer: one JSON object per record
            let mut out = Vec::new();
            let s = srecal::gnss::decode(&bytes[..], &mut out).map_err(|e| e.to_string())?;
            let lines = out.split(|&b| b == b'\n').filter(|l| !l.is_empty());
            for l in lines {
                serde_json::from_slice::<serde_json::Value>(l).map_err(|e| e.to_string())?;
            }
            if s != sum {
                return Err("decode() counts differ from the Decoder's".into());
            }
            Ok(())
        });
    }
    f.assert_clean("GNSS damaged fields");
}

// ------------------------------------------------------------------------------------
// Calibration documents

fn documents() -> Vec<Document> {
    let ds = small_dataset(4, 20);
    let doc = ds.truth.clone().unwrap();
    let mut without_system = doc.clone();
    without_system.system = None;
    let mut drifted = doc.clone();
    drifted.drift = Some(DriftDoc {
        groups: vec!["DRIFT_STEREO".into()],
        detected_epoch: 2,
        before: doc.values(),
        after: Some(CalibrationValues {
            epoch: 3,
            ..doc.values()
        }),
    });
    vec![doc, without_system, drifted]
}

/// A document that parses must survive a round trip, and be exported (`srecal export`)
/// or refused in `formats`.
fn use_document(doc: &Document, formats: &[Format]) -> Result<(), String> {
    let again = Document::from_json(&doc.to_json())
        .map_err(|e| format!("it parsed, but its own JSON does not: {e}"))?;
    if &again != doc {
        return Err("it does not round-trip".into());
    }
    for &format in formats {
        let _ = export(doc, 640, 480, format);
    }
    Ok(())
}

const FORMATS: [Format; 3] = [Format::Kalibr, Format::OpenCv, Format::Ros];

#[test]
fn calibration_documents_never_panic_and_refuse_truncation() {
    let mut f = Findings::default();
    for (k, doc) in documents().iter().enumerate() {
        for text in [doc.to_json_pretty(), doc.to_json()] {
            let end = text.trim_end().len();
            for cut in cut_points(text.len(), 1500, k as u64) {
                let t = &text[..cut];
                f.case(&format!("document {k} cut at {cut}"), t.as_bytes(), || {
                    match Document::from_json(t) {
                        Ok(_) if cut < end => Err("a cut-short document parsed".into()),
                        _ => Ok(()),
                    }
                });
            }
            for (i, (what, bytes)) in mutations(text.as_bytes(), 200 + k as u64, 1500)
                .into_iter()
                .enumerate()
            {
                // an export takes milliseconds: one format per document, a third of them
                let formats = if i % 3 == 0 {
                    &FORMATS[i / 3 % 3..][..1]
                } else {
                    &[]
                };
                f.case(&format!("document {k}: {what}"), &bytes, || {
                    // the CLI reads the file as UTF-8; lossily decoded, the damage still
                    // reaches the JSON parser
                    let text = String::from_utf8_lossy(&bytes);
                    match Document::from_json(&text) {
                        Ok(doc) => use_document(&doc, formats),
                        Err(e) if e.to_string().is_empty() => Err("an empty error".into()),
                        Err(_) => Ok(()),
                    }
                });
            }
        }
    }
    // nesting far deeper than any document: a recursion limit, not a stack overflow
    for deep in ["[".repeat(100_000), "{\"a\":".repeat(100_000)] {
        let text = format!("{{\"schema\":\"srecal.calibration/1\",\"left\":{deep}");
        f.case(
            "deeply nested",
            &text.as_bytes()[..64],
            || match Document::from_json(&text) {
                Ok(_) => Err("parsed".into()),
                Err(_) => Ok(()),
            },
        );
    }
    f.assert_clean("calibration document");
}

/// Values a document may carry in range of JSON but far from a camera: the export (the
/// `srecal export` command) must refuse or write them, never panic.
#[test]
fn exported_documents_with_extreme_values_never_panic() {
    let base = documents().remove(0).to_json();
    let v: serde_json::Value = serde_json::from_str(&base).unwrap();
    let extremes = [
        0.0,
        -0.0,
        1e-300,
        -1e-300,
        1e-9,
        1.0,
        -1.0,
        1e3,
        1e6,
        1e9,
        1e12,
        1e15,
        1e18,
        1e20,
        1e25,
        1e100,
        1e300,
        -1e300,
        f64::MAX,
        f64::MIN_POSITIVE,
        5e-324,
    ];
    let paths: Vec<Vec<&str>> = [
        "left.f",
        "left.cx",
        "left.cy",
        "left.k1",
        "left.k2",
        "left.k3",
        "right.f",
        "right.cx",
        "right.cy",
        "right.k1",
        "right.k2",
        "right.k3",
        "system.scale",
    ]
    .iter()
    .map(|p| p.split('.').collect())
    .collect();
    let mut f = Findings::default();
    for p in &paths {
        for &x in &extremes {
            let mut d = v.clone();
            let mut at = &mut d;
            for k in p {
                at = &mut at[*k];
            }
            *at = x.into();
            let text = d.to_string();
            let formats = &FORMATS[f.cases % 3..][..1];
            f.case(&format!("{} = {x:e}", p.join(".")), text.as_bytes(), || {
                let doc = Document::from_json(&text).map_err(|e| e.to_string())?;
                use_document(&doc, formats)
            });
        }
    }
    f.assert_clean("export of extreme documents");
}

// ------------------------------------------------------------------------------------
// Saved filter state

/// A 40-epoch dataset and the state saved after its epoch 36 (step 2 running).
fn saved_state() -> (Dataset, Saved) {
    let ds = small_dataset(40, 60);
    let cal = srecal::calibrator::Calibrator::new(
        nominal_calibration(&ds),
        config(&ds, Mode::Full, &PriorSigmas::default()),
        system_inputs(&ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    let mut saved = None;
    run_from(&ds, cal, None, |doc, cal| {
        if doc.epoch == 36 {
            saved = Some(persist::capture(doc, cal.estimator(), cal.system_estimator()).unwrap());
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    });
    let saved = saved.unwrap();
    assert!(
        saved.system.as_ref().is_some_and(|s| s.filter.is_some()),
        "the state should carry a running step-2 filter"
    );
    (ds, saved)
}

/// What a resumed run does with a state that loads: rebuild the estimators, run the
/// epochs after it, save.
fn resume(ds: &Dataset, s: &Saved) {
    let cal = persist::resume_calibrator(
        s,
        config(ds, Mode::Full, &PriorSigmas::default()),
        system_inputs(ds, ErrorModel::DEFAULT.into()),
        DriftConfig::default(),
    );
    run_from(ds, cal, Some(s), |doc, cal| {
        let _ = persist::capture(doc, cal.estimator(), cal.system_estimator());
        ControlFlow::Continue(())
    });
}

#[test]
fn saved_states_never_panic_refuse_truncation_and_resume_or_refuse() {
    let (ds, saved) = saved_state();
    let nominal = (ds.info.left, ds.info.right);
    let text = saved.to_json();
    assert_eq!(Saved::from_json(&text, nominal).unwrap(), saved);
    let mut f = Findings::default();

    for cut in cut_points(text.len(), 1500, 1) {
        let t = &text[..cut];
        f.case(
            &format!("state cut at {cut}"),
            t.as_bytes(),
            || match Saved::from_json(t, nominal) {
                Err(LoadError::Truncated(_)) => Ok(()),
                Err(e) => Err(format!("cut short but reported as: {e}")),
                Ok(_) => Err("a cut-short state loaded".into()),
            },
        );
    }

    let dir = TempDir::new("malformed", "persist");
    let path = dir.0.join("state.json");
    let (mut resumed, mut refused) = (0, 0);
    for (i, (what, bytes)) in mutations(text.as_bytes(), 300, 1500)
        .into_iter()
        .enumerate()
    {
        std::fs::write(&path, &bytes).unwrap();
        f.case(&format!("state: {what}"), &bytes, || {
            let s = match persist::load(&path, nominal) {
                Ok(s) => s,
                Err(e) => {
                    refused += 1;
                    let m = e.to_string();
                    return if m.is_empty() || m.contains('\n') {
                        Err(format!("not a one-line reason: {m:?}"))
                    } else {
                        Ok(())
                    };
                }
            };
            // resumed, for a third of the states (a run takes milliseconds)
            if i % 3 == 0 {
                resumed += 1;
                resume(&ds, &s);
            }
            Ok(())
        });
    }
    eprintln!("saved state: {resumed} damaged states loaded and resumed, {refused} refused");
    f.assert_clean("saved state");
}

/// Numbers of a state that JSON carries but no filter would write: loaded, they must be
/// refused or resume without a panic.
#[test]
fn saved_states_with_extreme_numbers_resume_or_are_refused() {
    let (ds, saved) = saved_state();
    let nominal = (ds.info.left, ds.info.right);
    let v: serde_json::Value = serde_json::from_str(&saved.to_json()).unwrap();
    fn numbers(v: &serde_json::Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        match v {
            serde_json::Value::Number(_) => out.push(path.clone()),
            serde_json::Value::Array(a) => a.iter().enumerate().for_each(|(i, x)| {
                path.push(i.to_string());
                numbers(x, path, out);
                path.pop();
            }),
            serde_json::Value::Object(o) => o.iter().for_each(|(k, x)| {
                path.push(k.clone());
                numbers(x, path, out);
                path.pop();
            }),
            _ => {}
        }
    }
    let mut paths = Vec::new();
    numbers(&v, &mut Vec::new(), &mut paths);
    let extremes = [1e308, -1e308, 1e-308, 0.0, -0.0, 1e150, -1.0, 1e-30];
    let mut rng = Rng::new(350);
    let (mut f, mut resumed) = (Findings::default(), 0);
    for i in 0..240 {
        let path = rng.pick(&paths);
        let x = extremes[i % extremes.len()];
        let mut d = v.clone();
        let mut at = &mut d;
        for k in path {
            at = match k.parse::<usize>() {
                Ok(n) if at.is_array() => &mut at[n],
                _ => &mut at[k.as_str()],
            };
        }
        *at = x.into();
        let text = d.to_string();
        f.case(
            &format!("{} = {x:e}", path.join(".")),
            text.as_bytes(),
            || {
                if let Ok(s) = Saved::from_json(&text, nominal) {
                    resumed += 1;
                    resume(&ds, &s);
                }
                Ok(())
            },
        );
    }
    eprintln!(
        "extreme states: {resumed} of {} loaded and resumed",
        f.cases
    );
    f.assert_clean("saved state with extreme numbers");
}

// ------------------------------------------------------------------------------------
// The daemon's configuration

#[test]
fn configuration_never_panics_and_names_where() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = TempDir::new("malformed", "config");
    let path = dir.0.join("srecal.toml");
    let mut f = Findings::default();
    let toml_tokens: &[&[u8]] = &[
        b"nan",
        b"+nan",
        b"-inf",
        b"inf",
        b"1e1000",
        b"9223372036854775807",
        b"9223372036854775808",
        b"-9223372036854775809",
        b"0",
        b"-1",
        b"1.0",
        b"\"\"",
        b"\"x\"",
        b"[]",
        b"{}",
        b"true",
        b"1979-05-27T07:32:00Z",
        b"\"\"\"",
        b"'''",
        b"[[a]]",
        b"\"\xc3\xa9\"",
        b"0x7fffffff",
        b"0o777",
        b"1_0",
    ];
    for (k, name) in ["vehicle.toml", "sim.toml"].iter().enumerate() {
        let original = std::fs::read(root.join("config").join(name)).unwrap();
        let check = |bytes: &[u8]| -> Result<(), String> {
            // `load` reads UTF-8 text and hands it to `parse`
            let parsed = match std::str::from_utf8(bytes) {
                Ok(text) => srecal::config::parse(text),
                Err(_) => {
                    std::fs::write(&path, bytes).unwrap();
                    srecal::config::load(&path)
                }
            };
            match parsed {
                Ok(cfg) => {
                    // what the daemon and `check-config` do with a valid file
                    let _ = cfg.summary();
                    let _ = cfg.gnss.serial_config();
                    let _ = srecal::persist::state_path(&cfg.persistence);
                    let _ = srecal::daemon::calibrator(&cfg, None);
                    Ok(())
                }
                Err(e) => {
                    let m = e.to_string();
                    if m.trim().is_empty() || m.contains('\n') {
                        return Err(format!("not a one-line message: {m:?}"));
                    }
                    if let Some(l) = e.line().filter(|&l| l == 0 || l > lines_of(bytes)) {
                        return Err(format!("line {l} is beyond the file: {m}"));
                    }
                    Ok(())
                }
            }
        };
        for cut in cut_points(original.len(), 700, k as u64) {
            f.case(&format!("{name} cut at {cut}"), &original[..cut], || {
                check(&original[..cut])
            });
        }
        for (what, bytes) in mutations(&original, 400 + k as u64, 800) {
            f.case(&format!("{name}: {what}"), &bytes, || check(&bytes));
        }
        // every value replaced by every TOML oddity
        let mut rng = Rng::new(450 + k as u64);
        let values: Vec<(usize, usize)> = line_spans(&original)
            .into_iter()
            .filter_map(|(s, e)| {
                let l = &original[s..e];
                let eq = l.iter().position(|&b| b == b'=')?;
                let end = l.iter().position(|&b| b == b'#').unwrap_or(l.len());
                (eq < end && !l.starts_with(b"#")).then_some((s + eq + 1, s + end))
            })
            .collect();
        for &(s, e) in &values {
            for _ in 0..4 {
                let t = *rng.pick(toml_tokens);
                let mut bytes = original.clone();
                bytes.splice(s..e, b" ".iter().chain(t).copied());
                let what = format!("{name}: value at {s} = {}", t.escape_ascii());
                f.case(&what, &bytes, || check(&bytes));
            }
        }
    }
    f.assert_clean("configuration");
}

// ------------------------------------------------------------------------------------
// KITTI and EuRoC recordings (small synthetic trees in their layouts)

fn write_all(root: &Path, files: &[(&str, String)]) {
    for (p, text) in files {
        let p = root.join(p);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }
}

fn kitti_tree(root: &Path) -> (PathBuf, Vec<(String, String)>) {
    let drive = "2011_09_26/2011_09_26_drive_0001_sync";
    let stamps: String = (0..3)
        .map(|i| format!("2011-09-26 13:02:{:02}.{:09}\n", 25 + i, 964_389_445 + i))
        .collect();
    let mut files = vec![
        (
            "2011_09_26/calib_cam_to_cam.txt".to_string(),
            "calib_time: 09-Jan-2012 13:57:47\n\
             S_rect_00: 1.242000e+03 3.750000e+02\n\
             P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n\
             P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
                .to_string(),
        ),
        (format!("{drive}/image_00/timestamps.txt"), stamps.clone()),
        (format!("{drive}/image_01/timestamps.txt"), stamps.clone()),
        (format!("{drive}/oxts/timestamps.txt"), stamps),
        (
            format!("{drive}/oxts/dataformat.txt"),
            "lat:   latitude (deg)\nlon:   longitude (deg)\nalt:   altitude (m)\n\
             roll:  roll (rad)\npitch: pitch (rad)\nyaw:   heading (rad)\nvf:    forward velocity (m/s)\n"
                .to_string(),
        ),
    ];
    for i in 0..3 {
        files.push((
            format!("{drive}/oxts/data/{i:010}.txt"),
            format!("49.01500{i} 8.43429{i} 116.43 0.035752 0.00903 -2.6087{i} 13.17\n"),
        ));
        for cam in ["image_00", "image_01"] {
            files.push((format!("{drive}/{cam}/data/{i:010}.png"), String::new()));
        }
    }
    (root.join(drive), files)
}

fn euroc_tree(root: &Path) -> (PathBuf, Vec<(String, String)>) {
    let yaml = |x: f64| {
        format!(
            "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\n\
             T_BS:\n  cols: 4\n  rows: 4\n  data: [0.0148655429818, -0.999880929698, 0.00414029679422, {x},\n\
             \x20        0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,\n\
             \x20       -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,\n\
             \x20        0.0, 0.0, 0.0, 1.0]\n\
             rate_hz: 20\nresolution: [752, 480]\ncamera_model: pinhole\n\
             intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv\n\
             distortion_model: radial-tangential\n\
             distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n"
        )
    };
    let t0: u64 = 1_403_715_273_262_142_976;
    let cams = |dt: u64| -> String {
        let mut s = "#timestamp [ns],filename\n".to_string();
        for i in 0..3 {
            let t = t0 + i * 50_000_000;
            s += &format!("{},{t}.png\n", t + dt);
        }
        s
    };
    let mut imu = "#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z\n".to_string();
    for i in 0..8 {
        imu += &format!(
            "{},-0.0020943951023931952,0.017453292519943295,0.0774926,9.0874956,0.1307553,-3.693838\n",
            t0 + i * 5_000_000
        );
    }
    let mut files = vec![
        ("mav0/cam0/sensor.yaml".to_string(), yaml(-0.0216401454975)),
        ("mav0/cam1/sensor.yaml".to_string(), yaml(0.0897)),
        ("mav0/cam0/data.csv".to_string(), cams(0)),
        ("mav0/cam1/data.csv".to_string(), cams(0)),
        ("mav0/imu0/data.csv".to_string(), imu),
    ];
    for i in 0..3 {
        let t = t0 + i * 50_000_000;
        for cam in ["cam0", "cam1"] {
            files.push((format!("mav0/{cam}/data/{t}.png"), String::new()));
        }
    }
    (root.join("mav0"), files)
}

#[test]
fn kitti_and_euroc_readers_never_panic() {
    let mut f = Findings::default();
    for (k, reader) in ["kitti", "euroc"].iter().enumerate() {
        let dir = TempDir::new("malformed", reader);
        let (top, files) = if k == 0 {
            kitti_tree(&dir.0)
        } else {
            euroc_tree(&dir.0)
        };
        let text_files: Vec<(&str, String)> =
            files.iter().map(|(p, t)| (p.as_str(), t.clone())).collect();
        write_all(&dir.0, &text_files);
        let mut readable = 0;
        let mut read = || -> Result<(), String> {
            let ok = if k == 0 {
                srecal::replay::kitti::read(&top)
                    .map(|d| GpsInsTrack::new(&d.gpsins))
                    .is_ok()
            } else {
                srecal::replay::euroc::read(&top)
                    .map(|s| s.baseline_m())
                    .is_ok()
            };
            // what `srecal replay` does with a recording that reads (one in 25: a replay
            // takes a tenth of a second, mostly waiting)
            if ok {
                readable += 1;
                if readable % 25 == 1 {
                    replay_unpaced(&top)?;
                }
            }
            Ok(())
        };
        read().unwrap();
        let baseline_ok = if k == 0 {
            srecal::replay::kitti::read(&top)
                .map(|d| d.frames.len())
                .unwrap()
        } else {
            srecal::replay::euroc::read(&top)
                .map(|s| s.frames.len())
                .unwrap()
        };
        assert_eq!(baseline_ok, 3, "{reader}: the synthetic tree reads");
        for (j, (p, text)) in files
            .iter()
            .enumerate()
            .filter(|(_, (p, _))| !p.ends_with(".png"))
        {
            let path = dir.0.join(p);
            for cut in cut_points(text.len(), 60, j as u64) {
                let bytes = &text.as_bytes()[..cut];
                std::fs::write(&path, bytes).unwrap();
                f.case(&format!("{p} cut at {cut}"), bytes, &mut read);
            }
            for (what, bytes) in mutations(text.as_bytes(), 500 + 50 * k as u64 + j as u64, 90) {
                std::fs::write(&path, &bytes).unwrap();
                f.case(&format!("{p}: {what}"), &bytes, &mut read);
            }
            std::fs::write(&path, text).unwrap();
        }
    }
    f.assert_clean("KITTI and EuRoC readers");
}

// ------------------------------------------------------------------------------------
// PGM images

#[test]
fn pgm_images_never_panic_and_refuse_truncation() {
    let mut img = FrameBuf::new(13, 7);
    for (i, p) in img.data.iter_mut().enumerate() {
        *p = (i * 37) as u8;
    }
    let mut encoded = Vec::new();
    pgm::encode(&img, &mut encoded);
    let commented = [
        b"P5 # made by hand\n# another comment\n13\t7 255\n".as_slice(),
        &img.data,
    ]
    .concat();
    let mut f = Findings::default();
    for (k, base) in [encoded, commented].iter().enumerate() {
        assert_eq!(pgm::decode(base).unwrap().data, img.data);
        for cut in 0..base.len() {
            f.case(
                &format!("image {k} cut at {cut}"),
                &base[..cut],
                || match pgm::decode(&base[..cut]) {
                    Ok(_) => Err("a cut-short image decoded".into()),
                    Err(_) => Ok(()),
                },
            );
        }
        for (what, bytes) in mutations(base, 600 + k as u64, 3000) {
            f.case(
                &format!("image {k}: {what}"),
                &bytes,
                || match pgm::decode(&bytes) {
                    Ok(b) if b.data.len() != b.width as usize * b.height as usize => Err(format!(
                        "{}×{} with {} bytes",
                        b.width,
                        b.height,
                        b.data.len()
                    )),
                    _ => Ok(()),
                },
            );
        }
    }
    f.assert_clean("PGM decoder");
}

// ------------------------------------------------------------------------------------
// Epoch times that a real-time replay cannot wait for

/// epochs.csv with these times (epochs 0, 1, 2…).
fn dataset_with_times(dir: &Path, times: &[&str], images: bool) {
    let ds = small_dataset(times.len(), 5);
    ds.write(dir).unwrap();
    let mut s = "epoch,t\n".to_string();
    for (i, t) in times.iter().enumerate() {
        s += &format!("{i},{t}\n");
    }
    std::fs::write(dir.join("epochs.csv"), s).unwrap();
    if images {
        let img = FrameBuf::new(ds.info.width, ds.info.height);
        for i in 0..times.len() as u32 {
            write_image(dir, DsSide::Left, i, &img).unwrap();
        }
    }
}

/// Regression: a dataset whose epoch times are finite but too far apart for a
/// `Duration` / `Instant` panicked in real-time pacing ("cannot convert float seconds to
/// Duration", "overflow when adding duration to instant"). The reader now refuses times
/// from 1e10 s on (nanoseconds written as seconds); below it a frame centuries ahead
/// is still a timeout, not a panic.
#[test]
fn realtime_dataset_frames_far_in_the_future_are_refused_not_panicked() {
    for late in ["1e20", "1.7976931348623157e308", "1e12"] {
        let dir = TempDir::new("malformed", &format!("realtime-refused-{late}"));
        dataset_with_times(&dir.0, &["0", "0.01", late], true);
        let e = DatasetSource::open(&dir.0, DsSide::Left)
            .err()
            .expect("refused");
        assert!(
            e.to_string().contains("epochs.csv line 4, column 2 (t)"),
            "{e}"
        );
    }
    let mut f = Findings::default();
    for (k, late) in ["9.9e9", "1e10", "4e9"].iter().enumerate() {
        let dir = TempDir::new("malformed", &format!("realtime-{k}"));
        dataset_with_times(&dir.0, &["0", "0.01", late], true);
        let what = format!("epoch times 0, 0.01, {late}");
        f.case(&what, late.as_bytes(), || {
            let mut src = DatasetSource::open(&dir.0, DsSide::Left)
                .map_err(|e| e.to_string())?
                .with_pacing(Pacing::RealTime);
            let mut buf = FrameBuf::default();
            for i in 0..2 {
                src.next_frame(&mut buf, Duration::from_millis(200))
                    .map_err(|e| format!("frame {i}: {e}"))?;
            }
            match src.next_frame(&mut buf, Duration::ZERO) {
                Err(CaptureError::Timeout | CaptureError::Other(_)) => Ok(()),
                r => Err(format!("the far frame gave {r:?}")),
            }
        });
    }
    f.assert_clean("real-time dataset source");
}

/// The same through `srecal replay --realtime` on a dataset without images (its frames
/// are the epoch times alone): refused at once with where, no pipeline thread panics
/// (before the reader's time limit, the capture threads panicked on such times).
#[test]
fn realtime_replay_of_far_epoch_times_does_not_panic() {
    install_hook();
    let dir = TempDir::new("malformed", "realtime-replay");
    dataset_with_times(&dir.0, &["0", "0.01", "1e20", "2e20"], false);
    let before = UNGUARDED_PANICS.load(Ordering::Relaxed);
    let summary = srecal::daemon::replay(&dir.0, true, false, Box::new(srecal::pipeline::NullSink));
    let after = UNGUARDED_PANICS.load(Ordering::Relaxed);
    assert_eq!(after, before, "a pipeline thread panicked: {summary:?}");
    let e = summary.err().expect("refused");
    assert!(
        e.to_string().contains("epochs.csv line 4, column 2 (t)"),
        "{e}"
    );
}

/// Regressions of `srecal export`: a document whose grid maps to NaN made nalgebra's SVD
/// panic ("Singular value was NaN"), and one with a principal point 2·10⁹ px away made
/// it iterate for ever. Both must now end, with a refusal or a (poor) fit.
#[test]
fn export_of_far_principal_points_ends_without_panic() {
    let docs = documents();
    let cases = [
        (0, "left", "cx", 1e12, Format::Kalibr),
        (0, "right", "k1", 1e100, Format::Ros),
        (1, "right", "cy", 2147483648.0, Format::OpenCv),
    ];
    for (k, camera, key, x, format) in cases {
        let mut v = serde_json::to_value(&docs[k]).unwrap();
        v[camera][key] = x.into();
        let doc = Document::from_json(&v.to_string()).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let r = guarded(|| export(&doc, 640, 480, format).map(|_| ()));
            let _ = tx.send(r);
        });
        let what = format!("document {k} with {camera}.{key} = {x:e}, {format}");
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(Ok(_)) => {}
            Ok(Err(panic)) => panic!("{what}: panicked: {panic}"),
            Err(_) => panic!("{what}: no answer within 20 s"),
        }
    }
}

/// Regression: `*+3` passed as the checksum 03 (`from_str_radix` takes a sign).
#[test]
fn a_signed_checksum_is_malformed() {
    for line in [
        "$GPHDT,274.07,T*+3",
        "$GPVTG,31.66,T,,M,0.02,N,0.04,K,A*+9",
        &format!("{}+{}", &nmea("GPHDT,274.07,T")[..16], "3"),
    ] {
        let (r, s) = decode_all(format!("{line}\r\n").as_bytes());
        assert!(r.is_empty() && s.malformed == 1, "{line}: {s}");
    }
    let (r, _) = decode_all(b"$GPHDT,274.07,T*03\r\n");
    assert_eq!(r.len(), 1, "the same sentence with its checksum as sent");
}
