//! The config loader: a TOML text and `--set` overrides (lines after a first `---` line).
#![no_main]

use libfuzzer_sys::fuzz_target;
use nxtbal::config::Config;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (toml, sets) = text.split_once("\n---\n").unwrap_or((text, ""));
    let overrides: Vec<String> = sets.lines().map(str::to_string).collect();
    if let Ok(c) = Config::from_toml_str(toml, "fuzz", &overrides) {
        c.validate().expect("a loaded config is valid");
    }
});
