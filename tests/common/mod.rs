//! Helpers of the service tests: start the real `focusreg serve` binary on free ports, talk to
//! it over HTTP/1.1 (a small blocking client on `std::net`) and gRPC (the generated tonic
//! client), make synthetic scenes with `focusreg synth`, compare registration results and read
//! the Prometheus text format.
//!
//! Every test binary uses a different subset, hence the `dead_code` allowance.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use focusreg::cloud::{ReadOptions, read_cloud};
use focusreg::eval::{Prediction, PredictionFile};
use focusreg::service::proto::registration_service_client::RegistrationServiceClient;
use focusreg::service::proto::{self, register_chunk, register_request, upload_model_chunk};
use focusreg::service::scene_input::pack_xyz_f32;
use tonic::transport::Channel;

pub const BIN: &str = env!("CARGO_BIN_EXE_focusreg");

/// Generous bounds: the tests run on small, shared CI machines in parallel.
pub const START_TIMEOUT: Duration = Duration::from_secs(60);
pub const READY_TIMEOUT: Duration = Duration::from_secs(120);

/// The registered service name health reports on.
pub const SERVICE_NAME: &str = "focusreg.v1.RegistrationService";

// ---------------------------------------------------------------------------------------------
// The server process
// ---------------------------------------------------------------------------------------------

/// A running `focusreg serve`, killed (SIGKILL) when dropped. Its standard error is collected
/// and printed when a test fails while it is alive, for diagnosis.
pub struct Server {
    child: Option<Child>,
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    pub data_dir: PathBuf,
    logs: Arc<Mutex<String>>,
}

impl Server {
    /// Starts a server on `127.0.0.1:0` (both ports) over `data_dir` with extra `serve` flags
    /// and returns once it printed its `focusreg listening ...` line (it may still be warming
    /// up: see [`Server::wait_ready`]).
    pub fn start(data_dir: &Path, extra: &[&str]) -> Server {
        Server::start_with_env(data_dir, extra, &[])
    }

    /// [`Server::start`] with environment variables set for the server (after the test
    /// environment's own `FOCUSREG_*` variables were removed).
    pub fn start_with_env(data_dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> Server {
        Server::start_in(Path::new(env!("CARGO_MANIFEST_DIR")), data_dir, extra, env)
    }

    /// [`Server::start_with_env`] with `cwd` as the working directory.
    pub fn start_in(cwd: &Path, data_dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> Server {
        let mut cmd = Command::new(BIN);
        cmd.current_dir(cwd);
        cmd.args(["serve", "--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0", "--data-dir"])
            .arg(data_dir)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .env("RUST_LOG", "info");
        // Settings of the environment the tests run in must not leak into the servers.
        for (k, _) in std::env::vars_os() {
            if k.to_string_lossy().starts_with("FOCUSREG_") {
                cmd.env_remove(k);
            }
        }
        cmd.envs(env.iter().copied());
        let mut child = cmd.spawn().expect("spawn focusreg serve");
        let logs = Arc::new(Mutex::new(String::new()));
        let stderr = child.stderr.take().expect("piped stderr");
        let sink = Arc::clone(&logs);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                let mut l = sink.lock().unwrap();
                l.push_str(&line);
                l.push('\n');
            }
        });
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel::<String>();
        std::thread::spawn(move || {
            // Keep reading after the first line so that the pipe never fills up.
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                let _ = tx.send(line);
            }
        });
        let t0 = Instant::now();
        let line = loop {
            match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(line) if line.starts_with("focusreg listening ") => break line,
                Ok(_) => {}
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if let Ok(Some(status)) = child.try_wait() {
                        panic!("focusreg serve exited before listening: {status}\n{}", logs.lock().unwrap());
                    }
                    if t0.elapsed() > START_TIMEOUT {
                        let _ = child.kill();
                        panic!("focusreg serve printed no listening line in {START_TIMEOUT:?}");
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    let status = child.wait().expect("wait");
                    panic!("focusreg serve closed stdout: {status}\n{}", logs.lock().unwrap());
                }
            }
        };
        let (http, grpc) = parse_listening_line(&line);
        Server { child: Some(child), http, grpc, data_dir: data_dir.to_path_buf(), logs }
    }

    /// Starts a server and waits until it is ready.
    pub fn start_ready(data_dir: &Path, extra: &[&str]) -> Server {
        let s = Server::start(data_dir, extra);
        s.wait_ready();
        s
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    /// Everything the server logged so far.
    pub fn logs(&self) -> String {
        self.logs.lock().unwrap().clone()
    }

    /// Polls `GET /readyz` until 200.
    pub fn wait_ready(&self) {
        let t0 = Instant::now();
        loop {
            if let Ok(r) = http_get(self.http, "/readyz")
                && r.status == 200
            {
                return;
            }
            assert!(t0.elapsed() < READY_TIMEOUT, "not ready in {READY_TIMEOUT:?}\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sends SIGTERM (graceful shutdown).
    pub fn sigterm(&self) {
        let status =
            Command::new("kill").args(["-TERM", &self.pid().to_string()]).status().expect("run kill");
        assert!(status.success(), "kill -TERM failed: {status}");
    }

    /// Waits for the process to exit, at most `timeout`; `None` if it is still running.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let t0 = Instant::now();
        let child = self.child.as_mut().expect("running");
        loop {
            if let Some(s) = child.try_wait().expect("try_wait") {
                self.child = None;
                return Some(s);
            }
            if t0.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL: a crash, as far as the data directory is concerned.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    /// A connected gRPC channel.
    pub async fn channel(&self) -> Channel {
        Channel::from_shared(self.grpc_url()).unwrap().connect().await.expect("connect gRPC")
    }

    /// A RegistrationService client with message limits large enough for any test scene.
    pub async fn client(&self) -> RegistrationServiceClient<Channel> {
        RegistrationServiceClient::new(self.channel().await)
            .max_decoding_message_size(256 << 20)
            .max_encoding_message_size(256 << 20)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if std::thread::panicking() && self.child.is_some() {
            let logs = self.logs();
            let lines: Vec<&str> = logs.lines().collect();
            let tail = lines[lines.len().saturating_sub(60)..].join("\n");
            eprintln!("---- server log (last lines) ----\n{tail}\n---- end of server log ----");
        }
        self.kill();
    }
}

/// `focusreg listening http=ADDR grpc=ADDR` -> (http, grpc).
pub fn parse_listening_line(line: &str) -> (SocketAddr, SocketAddr) {
    let mut http = None;
    let mut grpc = None;
    for word in line.split_whitespace() {
        if let Some(a) = word.strip_prefix("http=") {
            http = Some(a.parse().expect("http address"));
        } else if let Some(a) = word.strip_prefix("grpc=") {
            grpc = Some(a.parse().expect("grpc address"));
        }
    }
    let (http, grpc): (SocketAddr, SocketAddr) = (http.expect("http= in line"), grpc.expect("grpc= in line"));
    assert_ne!(http.port(), 0, "{line}");
    assert_ne!(grpc.port(), 0, "{line}");
    (http, grpc)
}

/// Polls `f` every 50 ms until it gives `Some`, at most `timeout`.
pub fn poll<T>(timeout: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < timeout, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A multi-threaded runtime for the gRPC parts of a test.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

// ---------------------------------------------------------------------------------------------
// HTTP/1.1
// ---------------------------------------------------------------------------------------------

#[derive(Debug, Clone)]
pub struct HttpResponse {
    pub status: u16,
    /// Header names lower-cased.
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpResponse {
    pub fn header(&self, name: &str) -> Option<&str> {
        let name = name.to_ascii_lowercase();
        self.headers.iter().find(|(k, _)| *k == name).map(|(_, v)| v.as_str())
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("status {}: body is not JSON ({e}): {}", self.status, self.text()))
    }

    /// The `kind` of a JSON error body.
    pub fn error_kind(&self) -> String {
        self.json()["kind"].as_str().unwrap_or_else(|| panic!("no kind in {}", self.text())).to_string()
    }
}

/// One request on a fresh connection (`Connection: close`), the whole response read back.
pub fn http_request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> std::io::Result<HttpResponse> {
    let mut stream = TcpStream::connect_timeout(&addr, Duration::from_secs(10))?;
    stream.set_read_timeout(Some(Duration::from_secs(120)))?;
    stream.set_write_timeout(Some(Duration::from_secs(60)))?;
    let mut head = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str(&format!("Content-Length: {}\r\n\r\n", body.len()));
    stream.write_all(head.as_bytes())?;
    // A server may answer (e.g. 413) and close before reading a large body: a failed write is
    // not the answer, the response is.
    let write_err = stream.write_all(body).and_then(|_| stream.flush()).err();
    let mut raw = Vec::new();
    match stream.read_to_end(&mut raw) {
        Ok(_) => {}
        Err(e) if !raw.is_empty() && e.kind() == std::io::ErrorKind::ConnectionReset => {}
        Err(e) => return Err(e),
    }
    if raw.is_empty()
        && let Some(e) = write_err
    {
        return Err(e);
    }
    parse_response(&raw)
}

pub fn http_get(addr: SocketAddr, path: &str) -> std::io::Result<HttpResponse> {
    http_request(addr, "GET", path, &[], &[])
}

fn parse_response(raw: &[u8]) -> std::io::Result<HttpResponse> {
    let bad = |m: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, m.to_string());
    let end = raw.windows(4).position(|w| w == b"\r\n\r\n").ok_or_else(|| bad("no end of headers"))?;
    let head = std::str::from_utf8(&raw[..end]).map_err(|_| bad("headers not UTF-8"))?;
    let mut lines = head.split("\r\n");
    let status_line = lines.next().ok_or_else(|| bad("no status line"))?;
    let status: u16 = status_line
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad("bad status line"))?;
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let mut body = raw[end + 4..].to_vec();
    let chunked =
        headers.iter().any(|(k, v)| k == "transfer-encoding" && v.to_ascii_lowercase().contains("chunked"));
    if chunked {
        body = dechunk(&body).ok_or_else(|| bad("bad chunked body"))?;
    } else if let Some(n) =
        headers.iter().find(|(k, _)| k == "content-length").and_then(|(_, v)| v.parse::<usize>().ok())
    {
        if body.len() < n {
            return Err(bad("truncated body"));
        }
        body.truncate(n);
    }
    Ok(HttpResponse { status, headers, body })
}

fn dechunk(mut b: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n")?;
        let size_text = std::str::from_utf8(&b[..eol]).ok()?;
        let size = usize::from_str_radix(size_text.split(';').next()?.trim(), 16).ok()?;
        b = &b[eol + 2..];
        if size == 0 {
            return Some(out);
        }
        out.extend_from_slice(b.get(..size)?);
        b = b.get(size + 2..)?;
    }
}

// ---------------------------------------------------------------------------------------------
// Models
// ---------------------------------------------------------------------------------------------

/// A built-in part as binary STL bytes (an upload).
pub fn builtin_stl(name: &str) -> Vec<u8> {
    let mut out = Vec::new();
    let mesh = focusreg::synth::shapes::builtin(name).expect("built-in part");
    focusreg::cloud::write::stl(&mut out, &mesh, focusreg::cloud::StlEncoding::Binary).unwrap();
    out
}

/// `PUT /v1/models/{id}`; asserts 202 and returns the model view.
pub fn http_upload(addr: SocketAddr, id: &str, bytes: &[u8]) -> serde_json::Value {
    let r = http_request(addr, "PUT", &format!("/v1/models/{id}"), &[], bytes).expect("upload");
    assert_eq!(r.status, 202, "upload of {id}: {}", r.text());
    r.json()
}

/// Polls `GET /v1/models/{id}` until `ready`; panics on `failed`.
pub fn wait_model_ready(addr: SocketAddr, id: &str) -> serde_json::Value {
    poll(READY_TIMEOUT, &format!("model {id} ready"), || {
        let r = http_get(addr, &format!("/v1/models/{id}")).expect("get model");
        assert_eq!(r.status, 200, "{}", r.text());
        let v = r.json();
        match v["status"].as_str() {
            Some("ready") => Some(v),
            Some("pending") => None,
            _ => panic!("model {id} did not become ready: {v}"),
        }
    })
}

/// Uploads over HTTP and waits until ready.
pub fn upload_ready(addr: SocketAddr, id: &str, bytes: &[u8]) -> serde_json::Value {
    http_upload(addr, id, bytes);
    wait_model_ready(addr, id)
}

// ---------------------------------------------------------------------------------------------
// Scenes
// ---------------------------------------------------------------------------------------------

/// A synthetic set of the `nut`: `DIR/models/nut.stl`, `DIR/scenes/<scene>/{scene.ply,gt.json}`.
pub struct SynthSet {
    pub root: PathBuf,
}

impl SynthSet {
    /// `focusreg synth --mesh builtin:nut` with few instances, so that registration is quick.
    pub fn make(root: &Path, scenes: usize, seed: u64) -> SynthSet {
        let out = Command::new(BIN)
            .args(["synth", "--mesh", "builtin:nut", "--n-min", "4", "--n-max", "6"])
            .args(["--scenes", &scenes.to_string(), "--seed", &seed.to_string(), "--out"])
            .arg(root)
            .env("RUST_LOG", "warn")
            .output()
            .expect("run focusreg synth");
        assert!(out.status.success(), "focusreg synth failed: {}", String::from_utf8_lossy(&out.stderr));
        SynthSet { root: root.to_path_buf() }
    }

    pub fn model_path(&self) -> PathBuf {
        self.root.join("models/nut.stl")
    }

    pub fn model_bytes(&self) -> Vec<u8> {
        std::fs::read(self.model_path()).expect("read nut.stl")
    }

    /// Scene names, sorted.
    pub fn scenes(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(self.root.join("scenes"))
            .expect("scenes dir")
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        v.sort();
        v
    }

    pub fn scene_path(&self, scene: &str) -> PathBuf {
        self.root.join("scenes").join(scene).join("scene.ply")
    }

    pub fn scene_file(&self, scene: &str) -> Vec<u8> {
        std::fs::read(self.scene_path(scene)).expect("read scene.ply")
    }

    /// The scene's points as packed little-endian float32 xyz.
    pub fn scene_xyz(&self, scene: &str) -> Vec<u8> {
        let cloud = read_cloud(&self.scene_path(scene), &ReadOptions::default()).expect("read scene");
        pack_xyz_f32(&cloud.points)
    }
}

// ---------------------------------------------------------------------------------------------
// Registration
// ---------------------------------------------------------------------------------------------

pub fn xyz_request(model: &str, xyz: Vec<u8>) -> proto::RegisterRequest {
    proto::RegisterRequest {
        model_id: model.to_string(),
        model_ids: Vec::new(),
        scene: Some(register_request::Scene::XyzF32(xyz.into())),
        options: None,
    }
}

/// The chunks of a `RegisterStream` call: a header, then `data` in pieces of `chunk` bytes.
pub fn stream_chunks(
    model: &str,
    encoding: proto::SceneEncoding,
    data: &[u8],
    chunk: usize,
) -> Vec<proto::RegisterChunk> {
    let header = proto::RegisterHeader {
        model_id: model.to_string(),
        encoding: encoding as i32,
        ..Default::default()
    };
    let mut msgs = vec![proto::RegisterChunk { part: Some(register_chunk::Part::Header(header)) }];
    msgs.extend(data.chunks(chunk).map(|c| proto::RegisterChunk {
        part: Some(register_chunk::Part::Data(bytes::Bytes::copy_from_slice(c))),
    }));
    msgs
}

/// The chunks of an `UploadModel` call: a header (format detected from the content), then
/// `data` in pieces of `chunk` bytes.
pub fn upload_chunks(id: &str, data: &[u8], chunk: usize) -> Vec<proto::UploadModelChunk> {
    let header = proto::UploadHeader { id: id.to_string(), ..Default::default() };
    let mut msgs = vec![proto::UploadModelChunk { part: Some(upload_model_chunk::Part::Header(header)) }];
    msgs.extend(data.chunks(chunk).map(|c| proto::UploadModelChunk {
        part: Some(upload_model_chunk::Part::Data(bytes::Bytes::copy_from_slice(c))),
    }));
    msgs
}

/// A gRPC answer as a prediction file (the format the evaluator reads).
pub fn grpc_to_predictions(r: &proto::RegisterResponse) -> PredictionFile {
    let instances = r
        .instances
        .iter()
        .map(|i| {
            let pose: [f64; 16] = i.pose.as_slice().try_into().expect("16 pose numbers");
            let c = i.center.expect("center");
            Prediction {
                pose,
                confidence: i.confidence,
                center: Some([c.x, c.y, c.z]),
                inlier_ratio: Some(i.inlier_ratio),
                extra: Default::default(),
            }
        })
        .collect();
    PredictionFile { instances, ..Default::default() }
}

/// The JSON answer of `POST /v1/models/{id}/register` as a prediction file.
pub fn http_to_predictions(body: &[u8]) -> PredictionFile {
    serde_json::from_slice(body).expect("registration JSON")
}

/// Asserts two results have the same instances in the same order, poses within `tol`.
pub fn assert_same_result(a: &PredictionFile, b: &PredictionFile, tol: f64, what: &str) {
    assert_eq!(
        a.instances.len(),
        b.instances.len(),
        "{what}: {} vs {} instances",
        a.instances.len(),
        b.instances.len()
    );
    for (k, (x, y)) in a.instances.iter().zip(&b.instances).enumerate() {
        let d = x.pose.iter().zip(&y.pose).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
        assert!(d <= tol, "{what}: instance {k} poses differ by {d:e}\n{:?}\n{:?}", x.pose, y.pose);
        assert!(
            (x.confidence - y.confidence).abs() <= tol,
            "{what}: instance {k} confidence {} vs {}",
            x.confidence,
            y.confidence
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Prometheus text format
// ---------------------------------------------------------------------------------------------

/// One sample line: `name{label="value",...} value`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub name: String,
    pub labels: BTreeMap<String, String>,
    pub value: f64,
}

/// The samples of a scrape (comments and blank lines skipped). Panics on a malformed line.
pub fn parse_prometheus(text: &str) -> Vec<Sample> {
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let name_end = line.find(['{', ' ']).unwrap_or_else(|| panic!("no value: {line}"));
        let name = line[..name_end].to_string();
        let mut labels = BTreeMap::new();
        let mut rest = &line[name_end..];
        if let Some(r) = rest.strip_prefix('{') {
            let mut chars = r.char_indices();
            let mut key = String::new();
            let close;
            loop {
                let (i, c) = chars.next().unwrap_or_else(|| panic!("unclosed labels: {line}"));
                match c {
                    '}' => {
                        close = i;
                        break;
                    }
                    ',' | ' ' => {}
                    '=' => {
                        assert_eq!(chars.next().map(|(_, c)| c), Some('"'), "label value not quoted: {line}");
                        let mut value = String::new();
                        loop {
                            match chars.next().unwrap_or_else(|| panic!("unterminated value: {line}")).1 {
                                '"' => break,
                                '\\' => match chars.next().map(|(_, c)| c) {
                                    Some('n') => value.push('\n'),
                                    Some(c) => value.push(c),
                                    None => panic!("bad escape: {line}"),
                                },
                                c => value.push(c),
                            }
                        }
                        labels.insert(std::mem::take(&mut key), value);
                    }
                    c => key.push(c),
                }
            }
            rest = &r[close + 1..];
        }
        let value_text = rest.split_whitespace().next().unwrap_or_else(|| panic!("no value: {line}"));
        let value = match value_text {
            "+Inf" => f64::INFINITY,
            "-Inf" => f64::NEG_INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("bad value {v:?}: {line}")),
        };
        out.push(Sample { name, labels, value });
    }
    out
}

/// A parsed scrape.
pub struct Metrics(pub Vec<Sample>);

impl Metrics {
    pub fn scrape(addr: SocketAddr) -> Metrics {
        let r = http_get(addr, "/metrics").expect("scrape");
        assert_eq!(r.status, 200);
        Metrics(parse_prometheus(&r.text()))
    }

    /// Samples of `name` whose labels include every `(key, value)` of `filter`.
    pub fn find<'a>(&'a self, name: &'a str, filter: &'a [(&str, &str)]) -> impl Iterator<Item = &'a Sample> {
        self.0.iter().filter(move |s| {
            s.name == name && filter.iter().all(|(k, v)| s.labels.get(*k).map(String::as_str) == Some(*v))
        })
    }

    /// Sum of the matching samples (0 when none).
    pub fn sum(&self, name: &str, filter: &[(&str, &str)]) -> f64 {
        self.find(name, filter).map(|s| s.value).sum()
    }

    pub fn has(&self, name: &str, filter: &[(&str, &str)]) -> bool {
        self.find(name, filter).next().is_some()
    }
}

// ---------------------------------------------------------------------------------------------
// Raw gRPC over HTTP/2
// ---------------------------------------------------------------------------------------------

/// A gRPC answer as it came over the wire.
#[derive(Debug)]
pub struct RawGrpcReply {
    /// `grpc-status` (from the headers of a trailers-only answer, else the trailers).
    pub code: i32,
    pub message: String,
    /// The response messages' bytes (length-prefixed frames, concatenated).
    pub body: Vec<u8>,
}

/// One unary gRPC call with `h2` directly: see [`raw_grpc`].
pub async fn raw_grpc_unary(
    addr: SocketAddr,
    path: &str,
    message: &impl prost::Message,
    headers: &[(&str, &str)],
) -> RawGrpcReply {
    raw_grpc(addr, path, &[message.encode_to_vec()], headers).await
}

/// One gRPC call with `h2` directly, sending the encoded `messages` as its request stream:
/// unlike tonic's channel, which enforces a `grpc-timeout` itself (and then reports CANCELLED
/// locally), this sends the header and waits for whatever the server answers.
pub async fn raw_grpc(
    addr: SocketAddr,
    path: &str,
    messages: &[Vec<u8>],
    headers: &[(&str, &str)],
) -> RawGrpcReply {
    let tcp = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let (client, connection) = h2::client::handshake(tcp).await.expect("HTTP/2 handshake");
    tokio::spawn(async move {
        let _ = connection.await;
    });
    let mut client = client.ready().await.expect("h2 ready");
    let mut req = tonic::codegen::http::Request::builder()
        .method("POST")
        .uri(format!("http://{addr}{path}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers");
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let (response, mut send) = client.send_request(req.body(()).unwrap(), false).expect("send request");
    let mut frames = Vec::new();
    for payload in messages {
        frames.push(0);
        frames.extend_from_slice(&(payload.len() as u32).to_be_bytes());
        frames.extend_from_slice(payload);
    }
    // The server may answer (a deadline already past, a limit) and close the stream before the
    // body is sent: then sending fails, and the answer is what counts.
    let _ = send.send_data(frames.into(), true);
    let response = response.await.expect("response");
    let (parts, mut body) = response.into_parts();
    let mut data = Vec::new();
    while let Some(chunk) = body.data().await {
        let chunk = chunk.expect("response body");
        let _ = body.flow_control().release_capacity(chunk.len());
        data.extend_from_slice(&chunk);
    }
    let trailers = body.trailers().await.expect("trailers");
    let field = |name: &str| {
        parts
            .headers
            .get(name)
            .or_else(|| trailers.as_ref().and_then(|t| t.get(name)))
            .map(|v| v.to_str().unwrap_or_default().to_string())
    };
    RawGrpcReply {
        code: field("grpc-status").expect("grpc-status").parse().expect("numeric grpc-status"),
        message: field("grpc-message").unwrap_or_default(),
        body: data,
    }
}

/// Runs the `focusreg` CLI with `args` (warnings only in its log) and fails the test, with its
/// stderr, unless it succeeds.
pub fn focusreg_ok(args: &[&str]) {
    let out = Command::new(BIN).args(args).env("RUST_LOG", "warn").output().expect("run focusreg");
    assert!(
        out.status.success(),
        "focusreg {args:?} failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}
