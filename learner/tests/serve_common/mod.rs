//! Shared by the `serve_*` tests: the real `learner serve` binary on a loopback port the OS
//! picks (`bind = "127.0.0.1:0"`; the address is read from its stderr), and a minimal HTTP/1.1
//! client over `std::net::TcpStream`.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A learner config that trains fast (as learner/tests/insertion_eval.rs): method `none` needs
/// no HGCIL training, tiny networks, updates from step 50.
pub fn tiny_config(steps: u64, seed: u64) -> String {
    format!(
        r#"task = "l-a2"
method = "none"
seed = {seed}
total_steps = {steps}
checkpoint_every = 0

[sac]
hidden = [16, 16]
batch_size = 16
learning_starts = 50
buffer_capacity = 1000
cuda = false
"#
    )
}

pub struct Service {
    pub child: Child,
    pub addr: String,
    pub stderr: Arc<Mutex<Vec<String>>>,
}

impl Service {
    /// Writes `serve.toml` (`extra` appended) into `dir` and starts `learner serve` with it.
    pub fn start(dir: &Path, extra: &str) -> Service {
        Self::start_with(dir, extra, |_| {})
    }

    pub fn start_with(dir: &Path, extra: &str, customise: impl FnOnce(&mut Command)) -> Service {
        let cfg = dir.join("serve.toml");
        let runs = dir.join("runs");
        std::fs::write(
            &cfg,
            format!(
                "bind = \"127.0.0.1:0\"\nruns_dir = \"{}\"\npoll_interval_ms = 50\nthreads_per_run = 1\n{extra}",
                runs.display()
            ),
        )
        .unwrap();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_learner"));
        cmd.args(["serve", "--config", cfg.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        customise(&mut cmd);
        let mut child = cmd.spawn().expect("starting learner serve");
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = std::sync::mpsc::channel();
        let pipe = child.stderr.take().unwrap();
        let lines = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                if let Some(rest) = line.split("listening on http://").nth(1) {
                    let addr = rest.split_whitespace().next().unwrap_or("").to_owned();
                    let _ = tx.send(addr);
                }
                lines.lock().unwrap().push(line);
            }
        });
        let addr = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(a) => a,
            Err(_) => {
                let _ = child.kill();
                panic!(
                    "learner serve did not report its address:\n{}",
                    stderr.lock().unwrap().join("\n")
                );
            }
        };
        Service {
            child,
            addr,
            stderr,
        }
    }

    pub fn log(&self) -> String {
        self.stderr.lock().unwrap().join("\n")
    }

    pub fn runs_dir(dir: &Path) -> PathBuf {
        dir.join("runs")
    }

    pub fn get(&self, path: &str) -> Response {
        http(&self.addr, "GET", path, None, &[])
    }

    pub fn post(&self, path: &str, body: &str) -> Response {
        http(&self.addr, "POST", path, Some(body), &[])
    }

    pub fn json(&self, path: &str) -> serde_json::Value {
        let r = self.get(path);
        assert_eq!(r.status, 200, "GET {path}: {}", r.body);
        r.json()
    }

    /// Polls `GET path` until `done` holds for its JSON, or panics after `timeout`.
    pub fn wait_for(
        &self,
        path: &str,
        timeout: Duration,
        what: &str,
        done: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let start = Instant::now();
        loop {
            let v = self.json(path);
            if done(&v) {
                return v;
            }
            assert!(
                start.elapsed() < timeout,
                "timed out waiting for {what}; last {path}: {v:#}\nservice log:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    pub fn sigterm(&self) {
        let pid = self.child.id() as i32;
        // SAFETY: a signal to our own child process.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    }

    /// SIGTERM, then the exit status (panics if it does not exit within `timeout`).
    pub fn stop(mut self, timeout: Duration) -> std::process::ExitStatus {
        self.sigterm();
        let start = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(
                start.elapsed() < timeout,
                "learner serve did not exit after SIGTERM:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // SIGTERM first so that its runs checkpoint and stop too, then make sure.
            self.sigterm();
            for _ in 0..200 {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[derive(Debug)]
pub struct Response {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: String,
}

impl Response {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {:?}", self.body))
    }

    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
}

fn write_request(
    stream: &mut TcpStream,
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
    headers: &[(&str, &str)],
) {
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if let Some(b) = body {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            b.len()
        ));
    }
    req.push_str("\r\n");
    if let Some(b) = body {
        req.push_str(b);
    }
    stream.write_all(req.as_bytes()).unwrap();
}

fn read_head(reader: &mut impl BufRead) -> (u16, Vec<(String, String)>) {
    let mut status_line = String::new();
    reader.read_line(&mut status_line).unwrap();
    let status = status_line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("bad status line {status_line:?}"));
    let mut headers = Vec::new();
    loop {
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some((k, v)) = line.split_once(':') {
            headers.push((k.trim().to_owned(), v.trim().to_owned()));
        }
    }
    (status, headers)
}

/// One request on a fresh connection (`Connection: close`: the body ends at EOF).
pub fn http(
    addr: &str,
    method: &str,
    path: &str,
    body: Option<&str>,
    headers: &[(&str, &str)],
) -> Response {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    write_request(&mut stream, addr, method, path, body, headers);
    let mut reader = BufReader::new(stream);
    let (status, headers) = read_head(&mut reader);
    let mut raw = Vec::new();
    reader.read_to_end(&mut raw).unwrap();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
    let bytes = if chunked { dechunk(&raw) } else { raw };
    Response {
        status,
        headers,
        body: String::from_utf8_lossy(&bytes).into_owned(),
    }
}

fn dechunk(mut raw: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let Some(eol) = raw.windows(2).position(|w| w == b"\r\n") else {
            return out;
        };
        let size = usize::from_str_radix(
            std::str::from_utf8(&raw[..eol])
                .unwrap()
                .split(';')
                .next()
                .unwrap()
                .trim(),
            16,
        )
        .unwrap();
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&raw[eol + 2..eol + 2 + size]);
        raw = &raw[eol + 2 + size + 2..];
    }
}

/// A Server-Sent Events event.
#[derive(Debug, Clone)]
pub struct SseEvent {
    pub event: String,
    pub id: Option<String>,
    pub data: String,
}

impl SseEvent {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.data).unwrap()
    }
}

/// An open `text/event-stream` response, read event by event.
pub struct SseStream {
    reader: BufReader<TcpStream>,
    pending: String,
    chunked: bool,
}

impl SseStream {
    pub fn open(addr: &str, path: &str, headers: &[(&str, &str)]) -> (u16, SseStream) {
        let mut stream = TcpStream::connect(addr).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(60)))
            .unwrap();
        write_request(&mut stream, addr, "GET", path, None, headers);
        let mut reader = BufReader::new(stream);
        let (status, headers) = read_head(&mut reader);
        let chunked = headers
            .iter()
            .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
        let content_type = headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case("content-type"))
            .map(|(_, v)| v.clone());
        if status == 200 {
            assert_eq!(content_type.as_deref(), Some("text/event-stream"));
        }
        (
            status,
            SseStream {
                reader,
                pending: String::new(),
                chunked,
            },
        )
    }

    fn fill(&mut self) -> bool {
        if self.chunked {
            let mut size_line = String::new();
            if self.reader.read_line(&mut size_line).unwrap_or(0) == 0 {
                return false;
            }
            let Ok(size) = usize::from_str_radix(size_line.trim(), 16) else {
                return false;
            };
            if size == 0 {
                return false;
            }
            let mut buf = vec![0; size + 2];
            if self.reader.read_exact(&mut buf).is_err() {
                return false;
            }
            self.pending
                .push_str(&String::from_utf8_lossy(&buf[..size]));
            true
        } else {
            let mut line = String::new();
            let n = self.reader.read_line(&mut line).unwrap_or(0);
            self.pending.push_str(&line);
            n > 0
        }
    }

    /// The next event (comments and keep-alives skipped), or None when the stream ends.
    pub fn next_event(&mut self) -> Option<SseEvent> {
        loop {
            if let Some(end) = self.pending.find("\n\n") {
                let block: String = self.pending.drain(..end + 2).collect();
                let mut ev = SseEvent {
                    event: "message".into(),
                    id: None,
                    data: String::new(),
                };
                let mut any = false;
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("event:") {
                        ev.event = v.trim().to_owned();
                        any = true;
                    } else if let Some(v) = line.strip_prefix("data:") {
                        if !ev.data.is_empty() {
                            ev.data.push('\n');
                        }
                        ev.data.push_str(v.strip_prefix(' ').unwrap_or(v));
                        any = true;
                    } else if let Some(v) = line.strip_prefix("id:") {
                        ev.id = Some(v.trim().to_owned());
                    }
                }
                if any {
                    return Some(ev);
                }
                continue;
            }
            if !self.fill() {
                return None;
            }
        }
    }

    /// Reads events until one satisfies `want` (returned) or `timeout` passes (panics).
    pub fn until(
        &mut self,
        timeout: Duration,
        what: &str,
        want: impl Fn(&SseEvent) -> bool,
    ) -> (SseEvent, Vec<SseEvent>) {
        let start = Instant::now();
        let mut seen = Vec::new();
        while start.elapsed() < timeout {
            match self.next_event() {
                Some(e) if want(&e) => return (e, seen),
                Some(e) => seen.push(e),
                None => panic!("stream ended before {what}; saw {seen:#?}"),
            }
        }
        panic!("no {what} within {timeout:?}; saw {seen:#?}");
    }
}
