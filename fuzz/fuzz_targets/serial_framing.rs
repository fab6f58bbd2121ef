//! The Bluetooth serial framing (a 2-byte length prefix per telegram) on any byte stream.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nxtbal::nxt::serial::{Framed, SetTimeout};
use std::io::{self, Read, Write};
use std::time::Duration;

struct Line<'a>(&'a [u8]);

impl Read for Line<'_> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = buf.len().min(self.0.len()).min(3);
        buf[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        Ok(n)
    }
}

impl Write for Line<'_> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl SetTimeout for Line<'_> {
    fn set_timeout(&mut self, _: Duration) -> io::Result<()> {
        Ok(())
    }
}

fuzz_target!(|data: &[u8]| {
    let mut framed = Framed::new(Line(data), "fuzz");
    while framed.recv(Duration::from_millis(1)).is_ok() {}
});
