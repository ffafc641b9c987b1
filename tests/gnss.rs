//! GPS/INS stream decoder: real captures (gpsd's decoded output as an oracle, the
//! NovAtel capture's CRCs), published NovAtel examples, and hostile input.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::Value;
use srecal::gnss::{Decoder, MAX_LINE, Record, Summary, TimeRef, decode, novatel_crc32};
use std::path::{Path, PathBuf};

/// ../shared/data, or `None` (and a message) when this checkout has no data folder.
fn data_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipped: {} not found", dir.display());
        None
    }
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
}

/// Decodes in one push, returning the records and the counters.
fn run(bytes: &[u8]) -> (Vec<Record>, Summary) {
    let mut decoder = Decoder::new();
    let mut records = Vec::new();
    decoder.push(bytes, |r| records.push(*r));
    decoder.finish(|r| records.push(*r));
    (records, decoder.summary())
}

/// The same, in random chunks (1 to 64 bytes), as a serial port delivers them.
fn run_chunked(bytes: &[u8], rng: &mut StdRng) -> (Vec<Record>, Summary) {
    let mut decoder = Decoder::new();
    let mut records = Vec::new();
    let mut rest = bytes;
    while !rest.is_empty() {
        let (chunk, tail) = rest.split_at(rng.gen_range(1..=64).min(rest.len()));
        decoder.push(chunk, |r| records.push(*r));
        rest = tail;
    }
    decoder.finish(|r| records.push(*r));
    (records, decoder.summary())
}

/// `$body*hh` with the right NMEA checksum.
fn nmea(body: &str) -> String {
    let sum = body.bytes().fold(0u8, |x, b| x ^ b);
    format!("${body}*{sum:02X}")
}

/// `#body*crc` (or `%body*crc`) with the right NovAtel CRC.
fn novatel(start: char, body: &str) -> String {
    format!("{start}{body}*{:08x}", novatel_crc32(body.as_bytes()))
}

/// The record of a single line, or the counters that say why there is none.
fn one(line: &str) -> Result<Record, Box<Summary>> {
    let (records, summary) = run(format!("{line}\r\n").as_bytes());
    match records.as_slice() {
        [r] => Ok(*r),
        _ => Err(Box::new(summary)),
    }
}

fn close(a: Option<f64>, b: f64, tol: f64) -> bool {
    a.is_some_and(|a| (a - b).abs() <= tol)
}

/// Every framed line is accounted for exactly once, and every record is plausible.
fn assert_sane(records: &[Record], s: &Summary, what: &str) {
    let outcomes = s.records
        + s.bad_checksums
        + s.unknown_sentences
        + s.no_fix
        + s.invalid_fields
        + s.malformed;
    assert_eq!(s.lines, outcomes, "{what}: {s}");
    assert_eq!(s.records, records.len() as u64, "{what}");
    for r in records {
        let ok = r.lat_deg.is_none_or(|v| (-90.0..=90.0).contains(&v))
            && r.lon_deg.is_none_or(|v| (-180.0..=180.0).contains(&v))
            && r.heading_deg.is_none_or(|v| (0.0..360.0).contains(&v))
            && r.roll_deg.is_none_or(|v| (-180.0..=180.0).contains(&v))
            && r.pitch_deg.is_none_or(|v| (-90.0..=90.0).contains(&v))
            && [r.h_m, r.h_msl_m, r.vel_n_mps, r.speed_mps]
                .iter()
                .all(|x| x.is_none_or(|v| v.abs() <= 1e5))
            && r.course_deg.is_none_or(|v| (0.0..360.0).contains(&v))
            && r.lat_deg.is_some() == r.lon_deg.is_some()
            && r.t.is_some() == r.time_ref.is_some()
            && match (r.time_ref, r.t) {
                (Some(TimeRef::UtcSod), Some(t)) => (0.0..86_401.0).contains(&t),
                // 1980-01-06 (GPS epoch) to 2100
                (Some(TimeRef::UtcUnix), Some(t)) => (315_964_800.0..4_102_444_800.0).contains(&t),
                (Some(TimeRef::GpsSow), Some(t)) => {
                    (0.0..=604_800.0).contains(&t) && r.week.is_some()
                }
                _ => true,
            };
        assert!(ok, "{what}: implausible {r:?}");
    }
}

#[test]
fn every_capture_decodes_plausibly_in_any_chunking() {
    let Some(data) = data_dir() else { return };
    let mut rng = StdRng::seed_from_u64(1);
    for folder in ["nmea/gpsd", "nmea/pynmeagps", "novatel"] {
        let mut total = [0u64; 8];
        for path in files(&data.join(folder)) {
            let bytes = std::fs::read(&path).unwrap();
            let what = path.display().to_string();
            let (records, s) = run(&bytes);
            assert_sane(&records, &s, &what);
            assert_eq!(
                run_chunked(&bytes, &mut rng),
                (records, s),
                "{what}: chunking changed the result"
            );

            // JSON Lines: one object per record, absent values omitted rather than null.
            let mut out = Vec::new();
            assert_eq!(decode(&bytes[..], &mut out).unwrap(), s);
            let text = String::from_utf8(out).unwrap();
            assert_eq!(text.lines().count() as u64, s.records);
            for line in text.lines() {
                let v: Value = serde_json::from_str(line).unwrap();
                let obj = v.as_object().unwrap();
                assert!(
                    obj["source"].is_string() && obj.values().all(|x| !x.is_null()),
                    "{line}"
                );
            }
            if path.extension().is_some_and(|e| e == "chk") {
                continue; // gpsd's JSON output, decoded above only to show it does no harm
            }
            let counts = [
                s.records,
                s.bad_checksums,
                s.unknown_sentences,
                s.no_fix,
                s.invalid_fields,
                s.malformed,
                s.junk_bytes,
                s.overlong_lines,
            ];
            for (t, c) in total.iter_mut().zip(counts) {
                *t += c;
            }
        }
        println!(
            "{folder}: records {}, bad checksums {}, unknown {}, no fix {}, invalid {}, malformed {}, junk bytes {}, over-long {}",
            total[0], total[1], total[2], total[3], total[4], total[5], total[6], total[7]
        );
    }
}

fn sod_of(iso: &str) -> f64 {
    let hms: Vec<f64> = iso[11..]
        .trim_end_matches('Z')
        .split(':')
        .map(|x| x.parse().unwrap())
        .collect();
    hms[0] * 3600.0 + hms[1] * 60.0 + hms[2]
}

fn unix_of(iso: &str) -> f64 {
    let (y, m, d): (i64, i64, i64) = (
        iso[0..4].parse().unwrap(),
        iso[5..7].parse().unwrap(),
        iso[8..10].parse().unwrap(),
    );
    let (y, m) = if m <= 2 { (y - 1, m + 9) } else { (y, m - 3) };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + (153 * m + 2) / 5 + d - 1;
    (era * 146_097 + doe - 719_468) as f64 * 86_400.0 + sod_of(iso)
}

/// gpsd's TPV reports (time, lat, lon) of a log.
fn tpvs(chk: &Path) -> Vec<(String, f64, f64)> {
    let text = std::fs::read_to_string(chk).unwrap_or_default();
    let values = text
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok());
    values
        .filter(|v| v["class"] == "TPV")
        .filter_map(|v| {
            Some((
                v["time"].as_str()?.to_string(),
                v["lat"].as_f64()?,
                v["lon"].as_f64()?,
            ))
        })
        .collect()
}

/// Every position gpsd reports from an NMEA log is one of ours: same UTC time of day
/// (gpsd moves old dates across GPS week roll-overs, so only the time of day is
/// compared here) and lat/lon within 1e-6 deg.
#[test]
fn gpsd_oracle_agrees_on_every_nmea_fix() {
    let Some(data) = data_dir() else { return };
    let (mut logs, mut fixes) = (0, 0);
    for path in files(&data.join("nmea/gpsd")) {
        if path.extension().is_none_or(|e| e != "log") {
            continue;
        }
        let (records, _) = run(&std::fs::read(&path).unwrap());
        let positions: Vec<_> = records
            .iter()
            .filter(|r| matches!(r.source, "GGA" | "RMC" | "GLL"))
            .collect();
        if positions.is_empty() {
            continue; // binary protocols (SiRF, GREIS, TSIP, …): gpsd decodes those, we do not
        }
        logs += 1;
        for (time, lat, lon) in tpvs(&path.with_extension("log.chk")) {
            let sod = sod_of(&time);
            let found = positions.iter().any(|r| {
                close(r.t.map(|t| t.rem_euclid(86_400.0)), sod, 1e-3)
                    && close(r.lat_deg, lat, 1e-6)
                    && close(r.lon_deg, lon, 1e-6)
            });
            assert!(
                found,
                "{}: no record for gpsd's {time} {lat} {lon}",
                path.display()
            );
            fixes += 1;
        }
    }
    assert!(
        logs >= 50 && fixes >= 1000,
        "only {logs} logs / {fixes} fixes compared"
    );
}

/// For recent logs (no roll-over games) the full UTC time agrees too: date from RMC/ZDA.
#[test]
fn gpsd_oracle_agrees_on_full_utc_time() {
    let Some(data) = data_dir() else { return };
    for name in [
        "gp-320fw-2019-03-28.log",
        "sirfstarv-nmea.log",
        "telit-he910.log",
        "ublox-8.log",
    ] {
        let path = data.join("nmea/gpsd").join(name);
        let (records, _) = run(&std::fs::read(&path).unwrap());
        let fixes = tpvs(&path.with_extension("log.chk"));
        assert!(fixes.len() >= 20, "{name}");
        for (time, lat, lon) in fixes {
            let t = unix_of(&time);
            let found = records.iter().any(|r| {
                matches!(r.source, "GGA" | "RMC")
                    && r.time_ref == Some(TimeRef::UtcUnix)
                    && close(r.t, t, 1e-3)
                    && close(r.lat_deg, lat, 1e-6)
                    && close(r.lon_deg, lon, 1e-6)
            });
            assert!(found, "{name}: no dated record for {time}");
        }
    }
}

#[test]
fn novatel_capture_crcs_pass_and_a_flipped_byte_fails() {
    let Some(data) = data_dir() else { return };
    let bytes = std::fs::read(data.join("novatel/gpgga-gprmc-bestpos.ascii.txt")).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    let logs: Vec<&str> = text
        .lines()
        .filter_map(|l| l.find('#').map(|i| &l[i..]))
        .collect();
    assert_eq!(logs.len(), 42); // 40 BESTPOSA, 2 TIMEA
    for log in &logs {
        let (body, crc) = log[1..].rsplit_once('*').unwrap();
        assert_eq!(
            format!("{:08x}", novatel_crc32(body.as_bytes())),
            crc,
            "{log}"
        );
        let mut flipped = body.as_bytes().to_vec();
        flipped[body.len() / 2] ^= 0x01;
        assert_ne!(format!("{:08x}", novatel_crc32(&flipped)), crc);
    }

    let (records, s) = run(&bytes);
    assert_eq!(
        (
            s.bad_checksums,
            s.invalid_fields,
            s.malformed,
            s.unknown_sentences
        ),
        (0, 0, 0, 2),
        "{s}"
    );
    let best: Vec<_> = records.iter().filter(|r| r.source == "BESTPOSA").collect();
    assert_eq!(best.len(), 40);
    let first = best[0];
    assert_eq!(
        (first.week, first.t, first.time_ref),
        (Some(1957), Some(339_804.75), Some(TimeRef::GpsSow))
    );
    assert_eq!(
        (first.lat_deg, first.lon_deg),
        (Some(29.44387747069), Some(-98.61473389841))
    );
    assert!(close(first.h_m, 255.7484 - 26.0, 1e-9) && first.h_msl_m == Some(255.7484));
    assert_eq!(
        (first.sd_n_m, first.sd_e_m, first.sd_d_m),
        (Some(2.1423), Some(2.2259), Some(4.1807))
    );
    assert_eq!(first.status.unwrap().as_str(), "SOL_COMPUTED");
    assert_eq!(first.pos_type.unwrap().as_str(), "SINGLE");

    // Each dated RMC, moved to GPS time (18 leap seconds in 2017), meets a BESTPOSA.
    let mut met = 0;
    for rmc in records
        .iter()
        .filter(|r| r.source == "RMC" && r.time_ref == Some(TimeRef::UtcUnix))
    {
        let gps = rmc.t.unwrap() - 315_964_800.0 + 18.0;
        let (week, sow) = ((gps / 604_800.0).floor(), gps.rem_euclid(604_800.0));
        let same = best
            .iter()
            .find(|b| b.week == Some(week as u16) && close(b.t, sow, 1e-3));
        let b = same.unwrap_or_else(|| panic!("no BESTPOSA at week {week} sow {sow}"));
        assert!(
            close(b.lat_deg, rmc.lat_deg.unwrap(), 1e-6)
                && close(b.lon_deg, rmc.lon_deg.unwrap(), 1e-6)
        );
        met += 1;
    }
    assert!(met >= 39);

    // One flipped byte inside a log: that log is a bad checksum, nothing else changes.
    let mut corrupt = bytes.clone();
    let at = bytes.windows(9).position(|w| w == b"#BESTPOSA").unwrap() + 40;
    corrupt[at] ^= 0x01;
    let (records2, s2) = run(&corrupt);
    assert_eq!((s2.bad_checksums, records2.len()), (1, records.len() - 1));
}

/// NovAtel's published examples (and public captures) check the CRC function against
/// values it did not compute itself.
#[test]
fn novatel_published_examples() {
    // SPAN manual, INSPVA log.
    let inspva = "#INSPVAA,COM1,0,31.0,FINESTEERING,1264,144088.000,00040000,5615,1541;1264,144088.002284950,\
        51.116827527,-114.037738908,401.191547167,354.846489850,108.429407241,-10.837482850,1.116219952,\
        -3.476059035,7.372686190,INS_ALIGNMENT_COMPLETE*af719fd9";
    let r = one(inspva).unwrap();
    assert_eq!(
        (r.source, r.week, r.t),
        ("INSPVAA", Some(1264), Some(144_088.002284950))
    );
    assert_eq!(
        (r.lat_deg, r.lon_deg, r.h_m),
        (
            Some(51.116827527),
            Some(-114.037738908),
            Some(401.191547167)
        )
    );
    assert_eq!(
        (r.vel_n_mps, r.vel_e_mps, r.vel_u_mps),
        (
            Some(354.846489850),
            Some(108.429407241),
            Some(-10.837482850)
        )
    );
    assert_eq!(
        (r.roll_deg, r.pitch_deg, r.heading_deg),
        (Some(1.116219952), Some(-3.476059035), Some(7.372686190))
    );
    assert_eq!(r.status.unwrap().as_str(), "INS_ALIGNMENT_COMPLETE");

    // OEM7 INSPVAX log (also printed in Unicore's UM981 manual).
    let inspvax = "#INSPVAXA,COM1,0,73.5,FINESTEERING,1695,309428.000,00000040,4e77,43562;INS_SOLUTION_GOOD,\
        INS_PSRSP,51.11637873403,-114.03825114994,1063.6093,-16.9000,-0.0845,-0.0464,-0.0127,0.138023492,\
        0.069459386,90.000923268,0.9428,0.6688,1.4746,0.0430,0.0518,0.0521,0.944295466,0.944567084,\
        1.000131845,3,0*e877c178";
    let r = one(inspvax).unwrap();
    assert_eq!(
        (r.source, r.week, r.t),
        ("INSPVAXA", Some(1695), Some(309_428.0))
    );
    assert!(close(r.h_m, 1063.6093 - 16.9, 1e-9) && r.h_msl_m == Some(1063.6093));
    assert_eq!(
        (r.roll_deg, r.pitch_deg, r.heading_deg),
        (Some(0.138023492), Some(0.069459386), Some(90.000923268))
    );
    assert_eq!(
        (r.sd_n_m, r.sd_e_m, r.sd_d_m),
        (Some(0.9428), Some(0.6688), Some(1.4746))
    );
    assert_eq!(
        (r.sd_roll_deg, r.sd_pitch_deg, r.sd_heading_deg),
        (Some(0.944295466), Some(0.944567084), Some(1.000131845))
    );
    assert_eq!(
        (r.status.unwrap().as_str(), r.pos_type.unwrap().as_str()),
        ("INS_SOLUTION_GOOD", "INS_PSRSP")
    );

    // Public captures: an event mark with INS solution, and the short INSPVA form.
    let mark = "#MARK1PVAA,USB1,0,92.0,EXACT,1753,238273.050,00000000,0000,470;1753,238273.050000025,\
        37.856359728,-122.494864165,110.390118713,16.041177523,-24.789919285,-1.752024973,-3.954175540,\
        4.393638450,32.292000751,INS_SOLUTION_GOOD*016857cc";
    let r = one(mark).unwrap();
    assert_eq!(
        (r.source, r.mark, r.week, r.t),
        ("MARK1PVAA", Some(1), Some(1753), Some(238_273.050000025))
    );
    assert_eq!(
        (r.lat_deg, r.heading_deg),
        (Some(37.856359728), Some(32.292000751))
    );
    let short = "%INSPVASA,2083,374524.200;2083,374524.200000000,31.51668826020,120.38636567293,13.9998,\
        13.1095,-12.9404,-0.0070,2.093819658,2.854168081,316.626703726,INS_SOLUTION_GOOD*8fc5adb1";
    let r = one(short).unwrap();
    assert_eq!(
        (r.source, r.week, r.t, r.heading_deg),
        ("INSPVASA", Some(2083), Some(374_524.2), Some(316.626703726))
    );

    for log in [inspva, inspvax, mark, short] {
        let (body, crc) = log[1..].rsplit_once('*').unwrap();
        assert_eq!(format!("{:08x}", novatel_crc32(body.as_bytes())), crc);
    }
}

/// MARK1TIMEA has no published example at hand: its CRC here is only self-consistent
/// (the function itself is validated by the real capture and the examples above).
#[test]
fn novatel_mark_time_and_hand_written_logs() {
    let body = "MARK1TIMEA,COM1,0,77.5,FINESTEERING,1358,422621.000,00000000,292e,2214;\
        1358,422621.000000500,-1.398163614e-08,7.812745577e-08,-14.000000002,VALID";
    let r = one(&novatel('#', body)).unwrap();
    assert_eq!(
        (r.source, r.mark, r.week, r.t),
        ("MARK1TIMEA", Some(1), Some(1358), Some(422_621.000000500))
    );
    assert_eq!(r.status.unwrap().as_str(), "VALID");
    assert_eq!(r.lat_deg, None);
    let mark2 = one(&novatel('#', &body.replace("MARK1", "MARK2"))).unwrap();
    assert_eq!((mark2.source, mark2.mark), ("MARK2TIMEA", Some(2)));

    // The serialised record carries only what the log has.
    let mut out = Vec::new();
    decode(format!("{}\n", novatel('#', body)).as_bytes(), &mut out).unwrap();
    let v: Value = serde_json::from_slice(&out).unwrap();
    let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort_unstable();
    assert_eq!(keys, ["mark", "source", "status", "t", "time_ref", "week"]);
    assert_eq!(v["time_ref"], "GPS_SOW");

    // A wrong CRC, a missing `;`, an unknown log and a short CRC are each counted.
    let good = novatel('#', body);
    let lines = [
        good.replace("*", "0*"),               // body changed: bad CRC
        novatel('#', &body.replace(';', ",")), // no header/data split
        novatel('#', "RANGEA,COM1,0,77.5,FINESTEERING,1358,1.0,0,0,0;1"), // valid, unused
        good[..good.len() - 2].to_string(),    // CRC cut short
    ];
    let (records, s) = run(lines.join("\n").as_bytes());
    assert!(records.is_empty());
    assert_eq!(
        (s.bad_checksums, s.malformed, s.unknown_sentences),
        (1, 2, 1),
        "{s}"
    );
}

#[test]
fn pashr_attitude_from_the_trimble_capture() {
    let Some(data) = data_dir() else { return };
    let (records, s) = run(&std::fs::read(data.join("nmea/pynmeagps/trimble_nmea.log")).unwrap());
    // $PASHR,142509.000,179.885,T,-0.624,0.245,,0.029,0.029,0.502,2,3*17
    let [r] = records.as_slice() else {
        panic!("{records:?}")
    };
    assert_eq!(
        (r.source, r.t, r.time_ref),
        (
            "PASHR",
            Some(14.0 * 3600.0 + 25.0 * 60.0 + 9.0),
            Some(TimeRef::UtcSod)
        )
    );
    assert_eq!(
        (r.heading_deg, r.roll_deg, r.pitch_deg),
        (Some(179.885), Some(-0.624), Some(0.245))
    );
    assert_eq!(r.heave_m, None); // empty field: absent, not zero
    assert_eq!(
        (r.sd_roll_deg, r.sd_pitch_deg, r.sd_heading_deg),
        (Some(0.029), Some(0.029), Some(0.502))
    );
    assert_eq!((r.fix, r.status.unwrap().as_str()), (Some(2), "3"));
    // $PASHR,ARR,… and $PASHR,BTS,… are other Ashtech messages.
    assert_eq!(
        (s.unknown_sentences, s.bad_checksums, s.invalid_fields),
        (20, 0, 0)
    );
}

#[test]
fn nmea_talkers_heights_and_dates() {
    for talker in ["GP", "GN", "GL", "GA", "BD", "GB"] {
        let r = one(&nmea(&format!(
            "{talker}GGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,"
        )))
        .unwrap();
        assert_eq!(
            (r.source, r.t, r.time_ref),
            ("GGA", Some(34_070.0), Some(TimeRef::UtcSod))
        );
        assert!(
            close(r.lat_deg, 53.0 + 21.6802 / 60.0, 1e-12)
                && close(r.lon_deg, -(6.0 + 30.3372 / 60.0), 1e-12)
        );
        assert_eq!(
            (r.h_m, r.h_msl_m, r.fix),
            (Some(61.7 + 55.2), Some(61.7), Some(1))
        );
    }
    // Without a geoid separation the ellipsoidal height is unknown: omitted, not guessed.
    let r = one(&nmea(
        "GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,,M,,",
    ))
    .unwrap();
    assert_eq!((r.h_m, r.h_msl_m), (None, Some(61.7)));

    // RMC dates what follows; past midnight the date moves on.
    let stream = [
        nmea("GPGGA,235958.00,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,"),
        nmea("GPRMC,235959.00,A,5321.6802,N,00630.3372,W,1.0,90.0,311224,,,A"),
        nmea("GPGGA,000001.00,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,"),
        nmea("GPHDT,274.07,T"),
        nmea("GPZDA,000002.00,01,01,2025,00,00"),
    ]
    .join("\r\n");
    let (records, s) = run(stream.as_bytes());
    assert_eq!(s.records, 5, "{s}");
    let jan1 = 1_735_689_600.0; // 2025-01-01T00:00:00Z
    assert_eq!(
        (records[0].t, records[0].time_ref),
        (Some(86_398.0), Some(TimeRef::UtcSod))
    );
    assert_eq!(
        (records[1].t, records[1].time_ref),
        (Some(jan1 - 1.0), Some(TimeRef::UtcUnix))
    );
    assert!(
        close(records[1].speed_mps, 1852.0 / 3600.0, 1e-12) && records[1].course_deg == Some(90.0)
    );
    assert_eq!(records[2].t, Some(jan1 + 1.0));
    assert_eq!(
        (records[3].source, records[3].heading_deg, records[3].t),
        ("HDT", Some(274.07), None)
    );
    assert_eq!(records[4].t, Some(jan1 + 2.0));
}

/// A ZDA with a date that does not exist is refused, not rolled into March (and a
/// day a leap year has is taken).
#[test]
fn nmea_zda_with_an_impossible_date_is_refused() {
    for date in [
        "31,02,2024",
        "29,02,2025",
        "31,04,2024",
        "00,01,2024",
        "01,13,2024",
    ] {
        assert!(
            one(&nmea(&format!("GPZDA,123500.00,{date},00,00"))).is_err(),
            "{date}"
        );
    }
    let feb29 = 1_709_164_800.0; // 2024-02-29T00:00:00Z
    let r = one(&nmea("GPZDA,000001.00,29,02,2024,00,00")).unwrap();
    assert_eq!(r.t, Some(feb29 + 1.0));
    let r = one(&nmea("GPZDA,000001.00,29,02,2000,00,00")).unwrap();
    assert_eq!(r.t, Some(951_782_400.0 + 1.0), "2000 is a leap year");
}

/// One RMC with a far-off date (a valid one, good checksum) does not re-date the
/// clock; three in a row do (reviewer's input: an RMC dated 2069 re-dated everything).
#[test]
fn nmea_dates_move_only_by_a_day_unless_repeated() {
    let mar23 = 1_711_152_000.0; // 2024-03-23T00:00:00Z
    let gga = |hms: &str| {
        nmea(&format!(
            "GPGGA,{hms},5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,"
        ))
    };
    let rmc = |hms: &str, date: &str| {
        nmea(&format!(
            "GPRMC,{hms},A,5321.6802,N,00630.3372,W,1.0,90.0,{date},,,A"
        ))
    };
    let stream = [
        nmea("GPZDA,123500.00,23,03,2024,00,00"),
        rmc("123501.00", "230369"),
        gga("123502.00"),
        gga("123502.50"),
        rmc("123503.00", "230369"),
        rmc("123504.00", "230369"),
        gga("123505.00"),
    ]
    .join("\r\n");
    let (records, s) = run(stream.as_bytes());
    assert_eq!(s.records, 7, "{s}");
    let t: Vec<f64> = records.iter().map(|r| r.t.unwrap()).collect();
    let sod = |h: f64, m: f64, s: f64| 3600.0 * h + 60.0 * m + s;
    assert_eq!(
        t[1],
        mar23 + sod(12.0, 35.0, 1.0),
        "a lone far-off date is not taken"
    );
    assert_eq!(t[2], mar23 + sod(12.0, 35.0, 2.0));
    let mar23_2069 = mar23 + 16_436.0 * 86_400.0; // 45 years later, same day
    assert_eq!(
        t[5],
        mar23_2069 + sod(12.0, 35.0, 4.0),
        "three in a row re-date"
    );
    assert_eq!(t[6], mar23_2069 + sod(12.0, 35.0, 5.0));
}

#[test]
fn nan_and_empty_fields() {
    // NaN in an optional field is absent; in a required one the record is invalid.
    let r = one(&nmea(
        "GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,nan,M,55.2,M,,",
    ))
    .unwrap();
    assert_eq!((r.h_m, r.h_msl_m), (None, None));
    let r = one(&nmea(
        "PASHR,142509.000,179.885,T,-0.624,0.245,NaN,0.029,0.029,0.502,2,3",
    ))
    .unwrap();
    assert_eq!((r.heave_m, r.roll_deg), (None, Some(-0.624)));
    let invalid = |line: &str| match one(line) {
        Ok(r) => panic!("{r:?}"),
        Err(s) => s.invalid_fields,
    };
    assert_eq!(
        invalid(&nmea("PASHR,142509.000,179.885,T,nan,0.245,,,,,,")),
        1
    );
    assert_eq!(invalid(&nmea("PASHR,142509.000,,T,-0.624,0.245,,,,,,")), 1);
    assert_eq!(
        invalid(&nmea("PASHR,1425x9.000,179.885,T,-0.624,0.245,,,,,,")),
        1
    );
    let pva = |lat: &str, ve: &str| {
        novatel(
            '%',
            &format!(
                "INSPVASA,2083,374524.200;2083,374524.2,{lat},120.3,14.0,13.1,{ve},0.0,2.0,2.8,316.6,INS_SOLUTION_GOOD"
            ),
        )
    };
    assert_eq!(one(&pva("31.5", "nan")).unwrap().vel_e_mps, None);
    assert_eq!(invalid(&pva("nan", "1.0")), 1);
    assert_eq!(invalid(&pva("95.0", "1.0")), 1); // out of range
    assert_eq!(invalid(&pva("31.5x", "1.0")), 1);
    // A short PASHR (no accuracies, no flags) is still attitude.
    let r = one(&nmea("PASHR,142509.000,360.0,T,-0.624,0.245")).unwrap();
    assert_eq!(
        (r.heading_deg, r.sd_roll_deg, r.fix),
        (Some(0.0), None, None)
    );
}

#[test]
fn framing_counts_junk_truncation_and_overlong_lines() {
    let gga = nmea("GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,");
    let rmc = nmea("GNRMC,092751.000,A,5321.6802,N,00630.3372,W,0.02,31.66,280511,,,A");
    let mut stream = Vec::new();
    stream.extend_from_slice(format!("{gga}\r\n").as_bytes()); // record
    stream.extend_from_slice(b"\x00\xff\x01garbage\r\n"); // 10 junk bytes
    stream.extend_from_slice(format!("$GPGGA,{}\n", "1".repeat(10_000)).as_bytes()); // over-long
    stream.extend_from_slice(format!("{rmc}\n").as_bytes()); // record
    stream.extend_from_slice(b"$GPGGA,0927"); // truncated, glued to the next: malformed
    stream.extend_from_slice(format!("{gga}\n").as_bytes()); // record
    stream.extend_from_slice(format!("{}\n", gga.replace("61.7", "61.8")).as_bytes()); // bad checksum
    stream.extend_from_slice(format!("{}\n", nmea("GPGSV,1,1,01,05,40,083,46")).as_bytes()); // unknown
    stream.extend_from_slice(format!("{}\n", nmea("GPGGA,,,,,,0,00,,,M,,M,,")).as_bytes()); // no fix
    stream.extend_from_slice(
        format!(
            "{}\n",
            nmea("GPGGA,092750.000,9921.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,")
        )
        .as_bytes(),
    ); // invalid
    stream.extend_from_slice(b"# a comment\n"); // 11 junk bytes
    stream.extend_from_slice(format!("{gga}\x00{gga}").as_bytes()); // NUL ends a line; last has no line end
    let mut rng = StdRng::seed_from_u64(3);
    for (records, s) in [run(&stream), run_chunked(&stream, &mut rng)] {
        assert_sane(&records, &s, "stream");
        assert_eq!(s.records, 5, "{s}");
        assert_eq!(
            (
                s.bad_checksums,
                s.unknown_sentences,
                s.no_fix,
                s.invalid_fields
            ),
            (1, 1, 1, 1),
            "{s}"
        );
        assert_eq!(
            (s.malformed, s.overlong_lines, s.junk_bytes),
            (1, 1, 10 + 11 + 1),
            "{s}"
        );
        assert_eq!(s.bytes, stream.len() as u64);
        assert_eq!(s.to_string().lines().count(), 1);
        assert!(
            s.to_string()
                .starts_with("decoded 5 records (GGA 4, RMC 1)"),
            "{s}"
        );
    }
    // A line of exactly MAX_LINE bytes is kept; one more byte makes it over-long.
    for (len, over) in [(MAX_LINE, 0), (MAX_LINE + 1, 1)] {
        let line = format!("${}\n", "A".repeat(len - 1));
        assert_eq!(run(line.as_bytes()).1.overlong_lines, over);
    }
    // A sentence glued to an over-long line is kept, as after any other line.
    let glued = format!("$GPGGA,{}{}\r\n", "1".repeat(600), nmea("GPHDT,274.07,T"));
    let (records, s) = run(glued.as_bytes());
    assert_eq!((s.overlong_lines, records.len()), (1, 1), "{s}");
    assert_eq!(records[0].heading_deg, Some(274.07));
    // Every prefix of a sentence (a stream cut anywhere) is handled.
    for cut in 0..gga.len() {
        let (records, s) = run(&gga.as_bytes()[..cut]);
        assert!(
            records.is_empty() && s.lines == u64::from(cut > 0) && s.malformed == s.lines,
            "{cut}: {s}"
        );
    }
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = StdRng::seed_from_u64(42);
    // Bytes biased towards the syntax, so that random lines reach the parsers.
    let alphabet = b"$#%!*,.;-+0123456789ABCDEFGNPRMVTnaNiIS\r\n\x00\xff";
    let sentences = [
        nmea("GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,"),
        nmea("GNRMC,092751.000,A,5321.6802,N,00630.3372,W,0.02,31.66,280511,,,A"),
        nmea("PASHR,142509.000,179.885,T,-0.624,0.245,,0.029,0.029,0.502,2,3"),
        novatel(
            '#',
            "INSPVAA,COM1,0,31.0,FINESTEERING,1264,144088.000,00040000,5615,1541;1264,144088.0,51.1,-114.0,401.1,0.1,0.2,0.3,1.1,-3.4,7.3,INS_SOLUTION_GOOD",
        ),
    ];
    for round in 0..300 {
        let mut bytes: Vec<u8> = (0..rng.gen_range(0..3000))
            .map(|_| {
                if rng.gen_bool(0.5) {
                    rng.r#gen()
                } else {
                    alphabet[rng.gen_range(0..alphabet.len())]
                }
            })
            .collect();
        // Real sentences with random damage, inserted at random places.
        for _ in 0..rng.gen_range(0..8) {
            let mut s = sentences[rng.gen_range(0..sentences.len())]
                .clone()
                .into_bytes();
            if rng.gen_bool(0.5) {
                let i = rng.gen_range(0..s.len());
                s[i] = alphabet[rng.gen_range(0..alphabet.len())];
            }
            let at = rng.gen_range(0..=bytes.len());
            bytes.splice(at..at, s.into_iter().chain(*b"\r\n"));
        }
        let (records, s) = run(&bytes);
        assert_sane(&records, &s, &format!("round {round}"));
        assert_eq!(run_chunked(&bytes, &mut rng), (records, s), "round {round}");
    }
}

/// Damaged fields behind valid checksums, so every parser (the nmea crate's included)
/// sees garbage it cannot reject by checksum: real sentences with fields replaced by
/// awkward tokens, and sentences of random characters.
#[test]
fn random_fields_with_valid_checksums_never_panic() {
    let mut rng = StdRng::seed_from_u64(7);
    let tokens = [
        "", "nan", "NaN", "inf", "-inf", "-1", "999999", "12.5", "A", "V", "N", "x", "1e308", "-0",
        "+5", ".", "00", "2359", "T",
    ];
    let templates = [
        "GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,",
        "GNRMC,092751.000,A,5321.6802,N,00630.3372,W,0.02,31.66,280511,,,A",
        "GPGLL,5321.6802,N,00630.3372,W,092751.000,A,A",
        "GNGNS,092751.00,5321.6802,N,00630.3372,W,AN,08,1.0,61.7,55.2,,",
        "GPZDA,092751.00,28,05,2011,00,00",
        "GPGST,092751.00,1.2,0.9,0.8,45.0,0.9,0.8,1.7",
        "GPVTG,31.66,T,,M,0.02,N,0.04,K,A",
        "GPHDT,274.07,T",
        "PASHR,142509.000,179.885,T,-0.624,0.245,0.1,0.029,0.029,0.502,2,3",
        "#INSPVAA,COM1,0,31.0,FINESTEERING,1264,144088.000,00040000,5615,1541;1264,144088.0,51.1,-114.0,401.1,0.1,0.2,0.3,1.1,-3.4,7.3,INS_SOLUTION_GOOD",
        "#INSPVAXA,COM1,0,73.5,FINESTEERING,1695,309428.000,00000040,4e77,43562;INS_SOLUTION_GOOD,INS_PSRSP,51.1,-114.0,1063.6,-16.9,0.0,0.0,0.0,0.1,0.1,90.0,0.9,0.6,1.4,0.04,0.05,0.05,0.9,0.9,1.0,3,0",
        "#BESTPOSA,ICOM1,0,80.0,FINESTEERING,1957,339804.750,00000800,7145,6938;SOL_COMPUTED,SINGLE,29.4,-98.6,255.7,-26.0,WGS84,2.1,2.2,4.1,\"\",0.000,0.000,8,8,8,0,0,02,00,01",
        "#MARK1TIMEA,COM1,0,77.5,FINESTEERING,1358,422621.000,00000000,292e,2214;1358,422621.0000005,-1.3e-08,7.8e-08,-14.0,VALID",
        "%INSPVASA,2083,374524.200;2083,374524.2,31.5,120.3,13.9,13.1,-12.9,0.0,2.0,2.8,316.6,INS_SOLUTION_GOOD",
    ];
    let alphabet = b"0123456789.,,,,;-+NSEWATVMKnaife";
    let (mut records, mut invalid) = (0, 0);
    for round in 0..20_000 {
        let template = templates[rng.gen_range(0..templates.len())];
        let (start, body) = match template.as_bytes()[0] {
            b'#' | b'%' => (template.chars().next().unwrap(), &template[1..]),
            _ => ('$', template),
        };
        let body: String = if round % 4 == 0 {
            let name = body.split(',').next().unwrap();
            let noise: String = (0..rng.gen_range(0..100))
                .map(|_| alphabet[rng.gen_range(0..alphabet.len())] as char)
                .collect();
            format!("{name},{noise}")
        } else {
            let mut fields: Vec<&str> = body.split(',').collect();
            for _ in 0..rng.gen_range(1..4) {
                let i = rng.gen_range(1..fields.len());
                fields[i] = tokens[rng.gen_range(0..tokens.len())];
            }
            fields.truncate(rng.gen_range(1..=fields.len() + 2).min(fields.len()));
            fields.join(",")
        };
        let line = if start == '$' {
            nmea(&body)
        } else {
            novatel(start, &body)
        };
        let (r, s) = run(line.as_bytes());
        assert_sane(&r, &s, &line);
        assert_eq!((s.lines, s.bad_checksums), (1, 0), "{line}");
        records += s.records;
        invalid += s.invalid_fields;
    }
    assert!(
        records > 1000 && invalid > 3000,
        "{records} records, {invalid} invalid"
    );
}
