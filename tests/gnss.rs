use srecal::gnss::*;
use serde_json::Value;
fn sod_of(iso: &str) -> Option<f64> {
    let t = iso.split('T').nth(1)?.trim_end_matches('Z');
    let mut p = t.split(':');
    let h: f64 = p.next()?.parse().ok()?; let m: f64 = p.next()?.parse().ok()?; let s: f64 = p.next()?.parse().ok()?;
    Some(h*3600.0+m*60.0+s)
}
#[test]
fn explore() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/nmea/gpsd");
    let mut files: Vec<_> = std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().map_or(false, |e| e == "log")).collect();
    files.sort();
    for p in files {
        let data = std::fs::read(&p).unwrap();
        let mut recs = Vec::new();
        let mut d = Decoder::new(); d.push(&data, |r| recs.push(*r)); d.finish(|r| recs.push(*r));
        let chk = std::fs::read_to_string(p.with_extension("log.chk")).unwrap_or_default();
        let (mut n, mut ok) = (0, 0);
        let mut first_bad = None;
        for l in chk.lines() {
            let Ok(v) = serde_json::from_str::<Value>(l) else { continue };
            if v["class"] != "TPV" { continue }
            let (Some(tm), Some(lat), Some(lon)) = (v["time"].as_str(), v["lat"].as_f64(), v["lon"].as_f64()) else { continue };
            let sod = sod_of(tm).unwrap();
            n += 1;
            let hit = recs.iter().any(|r| matches!(r.source, "GGA"|"RMC") && r.t.is_some_and(|t| ((t.rem_euclid(86400.0)) - sod).abs() < 1e-3) && (r.lat_deg.unwrap()-lat).abs() < 1e-6 && (r.lon_deg.unwrap()-lon).abs() < 1e-6);
            if hit { ok += 1 } else if first_bad.is_none() { first_bad = Some(l.chars().take(150).collect::<String>()) }
        }
        println!("{:40} {ok}/{n} {}", p.file_name().unwrap().to_string_lossy(), first_bad.unwrap_or_default());
    }
}
