//! The result-file loader (`tune`'s `result.toml`): an error, or a result whose config loads
//! and that writes back to a file that loads to the same text.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nxtbal::config::result::TuneResult;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(r) = TuneResult::from_toml_str(text, "fuzz") {
        assert!(r.config(&[]).is_ok());
        let written = r.to_toml_string();
        let again = TuneResult::from_toml_str(&written, "again").expect("a written result loads");
        assert_eq!(again.to_toml_string(), written);
    }
});
