//! `focusreg client`: talk to a running server over gRPC without writing code.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Args as ClapArgs, Subcommand};
use focusreg::service::proto::registration_service_client::RegistrationServiceClient;
use focusreg::service::proto::{self, register_chunk, upload_model_chunk};
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// gRPC address of the server.
    #[arg(long, env = "FOCUSREG_SERVER", default_value = "http://127.0.0.1:50051", global = true)]
    server: String,
    /// API key sent as `authorization: Bearer <key>` (prefer the environment variable).
    #[arg(long, env = "FOCUSREG_API_KEY", hide_env_values = true, global = true)]
    api_key: Option<String>,
    /// CA certificate (PEM) that signed the server's certificate: connect over TLS (use an
    /// `https://` server address).
    #[arg(long, env = "FOCUSREG_TLS_CA", global = true)]
    tls_ca: Option<PathBuf>,
    /// Client certificate (PEM) for a server that requires mutual TLS; with `--tls-client-key`.
    #[arg(long, env = "FOCUSREG_TLS_CLIENT_CERT", global = true, requires = "tls_client_key")]
    tls_client_cert: Option<PathBuf>,
    #[arg(long, env = "FOCUSREG_TLS_CLIENT_KEY", global = true, requires = "tls_client_cert")]
    tls_client_key: Option<PathBuf>,
    #[command(subcommand)]
    command: ClientCommand,
}

#[derive(Subcommand, Debug)]
enum ClientCommand {
    /// Upload a CAD model (STL / OBJ / PLY mesh or a point cloud) as a new version of ID.
    Upload {
        #[arg(long)]
        id: String,
        file: PathBuf,
        /// Units of the file (`m`, `cm`, `mm` or `in`).
        #[arg(long, default_value = "m")]
        units: String,
        /// Wait until the model is ready (or failed).
        #[arg(long)]
        wait: bool,
    },
    /// Register a scene file against model ID and print the JSON result.
    Register {
        /// The model id; repeat it (or give `a,b`) to find several parts in one scene.
        #[arg(long, required = true, value_delimiter = ',')]
        model: Vec<String>,
        scene: PathBuf,
        #[arg(long)]
        max_instances: Option<u32>,
        #[arg(long)]
        min_confidence: Option<f64>,
        /// Deadline in milliseconds (sent as grpc-timeout).
        #[arg(long)]
        timeout_ms: Option<u64>,
        #[command(flatten)]
        frame: super::common::FrameArgs,
        #[command(flatten)]
        encoding: super::common::SceneArgs,
        /// A named camera (`focusreg client camera put`): its pose, ROI, intrinsics, depth scale
        /// and units apply where this command gives none.
        #[arg(long)]
        camera: Option<String>,
    },
    /// Named cameras: calibration stored once on the server.
    #[command(subcommand)]
    Camera(CameraCommand),
    /// List the registry's models.
    List,
    /// Show one model.
    Get { id: String },
    /// Delete a model.
    Delete { id: String },
}

#[derive(Subcommand, Debug)]
enum CameraCommand {
    /// Store (or replace) camera ID.
    Put {
        id: String,
        /// Camera -> robot base: 16 comma-separated numbers, row-major, translation in `--units`.
        #[arg(long, allow_hyphen_values = true)]
        pose: Option<String>,
        /// Depth images: `fx,fy,cx,cy` in pixels.
        #[arg(long)]
        intrinsics: Option<String>,
        /// Depth images: metres per count.
        #[arg(long)]
        depth_scale: Option<f64>,
        /// Region of interest in the output frame: `xmin,ymin,zmin,xmax,ymax,zmax`.
        #[arg(long, allow_hyphen_values = true)]
        roi: Option<String>,
        /// Units of the camera's scans, of `--pose`'s translation and of `--roi`.
        #[arg(long, default_value = "")]
        units: String,
    },
    Get {
        id: String,
    },
    List,
    Delete {
        id: String,
    },
}

/// Chunk size of streamed uploads and scenes.
const CHUNK: usize = 1 << 20;

pub fn run(args: Args) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async move {
        let mut endpoint = Channel::from_shared(args.server.clone())?;
        if let Some(ca) = &args.tls_ca {
            let read = |p: &PathBuf| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
            let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca)?));
            if let (Some(cert), Some(key)) = (&args.tls_client_cert, &args.tls_client_key) {
                tls = tls.identity(Identity::from_pem(read(cert)?, read(key)?));
            }
            endpoint = endpoint.tls_config(tls)?;
        }
        let channel = endpoint.connect().await.with_context(|| format!("connecting to {}", args.server))?;
        let auth: Option<MetadataValue<Ascii>> = match &args.api_key {
            Some(k) => Some(format!("Bearer {k}").parse().context("the API key must be printable ASCII")?),
            None => None,
        };
        let mut client =
            RegistrationServiceClient::with_interceptor(channel, move |mut req: tonic::Request<()>| {
                if let Some(v) = &auth {
                    req.metadata_mut().insert("authorization", v.clone());
                }
                Ok(req)
            })
            .max_decoding_message_size(256 << 20);
        match args.command {
            ClientCommand::Upload { id, file, units, wait } => {
                let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
                let format = file.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default();
                let mut msgs = vec![proto::UploadModelChunk {
                    part: Some(upload_model_chunk::Part::Header(proto::UploadHeader {
                        id: id.clone(),
                        format,
                        units,
                    })),
                }];
                msgs.extend(bytes.chunks(CHUNK).map(|c| proto::UploadModelChunk {
                    part: Some(upload_model_chunk::Part::Data(bytes::Bytes::copy_from_slice(c))),
                }));
                let mut info = client.upload_model(tokio_stream::iter(msgs)).await?.into_inner();
                while wait && info.status == proto::ModelStatus::Pending as i32
                    || wait && info.pending_version.is_some() && info.error.is_empty()
                {
                    tokio::time::sleep(Duration::from_millis(200)).await;
                    info = client.get_model(proto::GetModelRequest { id: id.clone() }).await?.into_inner();
                }
                println!("{}", serde_json::to_string_pretty(&info_json(&info))?);
            }
            ClientCommand::Register {
                model,
                scene,
                max_instances,
                min_confidence,
                timeout_ms,
                frame,
                encoding,
                camera,
            } => {
                // Checked here as the server would, so that a typo fails before the upload.
                frame.frame()?;
                let numbers = |what: &str, v: &Option<String>| {
                    focusreg::service::convert::numbers_by_name(what, v.as_deref().unwrap_or(""))
                };
                let bytes = std::fs::read(&scene).with_context(|| format!("reading {}", scene.display()))?;
                let header = proto::RegisterHeader {
                    model_id: model.first().cloned().unwrap_or_default(),
                    model_ids: model.get(1..).unwrap_or_default().to_vec(),
                    encoding: match encoding.encoding.as_str() {
                        "file" => proto::SceneEncoding::File,
                        "depth-png" => proto::SceneEncoding::DepthPng,
                        "depth-f32" => proto::SceneEncoding::DepthF32,
                        other => anyhow::bail!("--encoding {other}: file, depth-png or depth-f32"),
                    } as i32,
                    options: Some(proto::RegisterOptions {
                        method: proto::Method::Unspecified as i32,
                        non_finite: proto::NonFinite::Unspecified as i32,
                        max_instances: max_instances.unwrap_or(0),
                        min_confidence,
                        units: frame.units.clone(),
                        camera_pose: numbers("camera_pose", &frame.camera_pose)?,
                        roi: numbers("roi", &frame.roi)?,
                        sort: frame.sort.clone(),
                        camera: camera.unwrap_or_default(),
                        depth: (!encoding.is_file())
                            .then(|| {
                                encoding.depth().map(|d| proto::DepthImage {
                                    intrinsics: d.intrinsics,
                                    depth_scale: d.depth_scale_m,
                                    width: d.width,
                                    height: d.height,
                                })
                            })
                            .transpose()?,
                    }),
                };
                let mut msgs =
                    vec![proto::RegisterChunk { part: Some(register_chunk::Part::Header(header)) }];
                msgs.extend(bytes.chunks(CHUNK).map(|c| proto::RegisterChunk {
                    part: Some(register_chunk::Part::Data(bytes::Bytes::copy_from_slice(c))),
                }));
                let mut req = tonic::Request::new(tokio_stream::iter(msgs));
                if let Some(ms) = timeout_ms {
                    req.set_timeout(Duration::from_millis(ms));
                }
                let r = client.register_stream(req).await?.into_inner();
                println!("{}", serde_json::to_string_pretty(&response_json(&r))?);
            }
            ClientCommand::Camera(cmd) => {
                let numbers = |what: &str, v: &Option<String>| {
                    focusreg::service::convert::numbers_by_name(what, v.as_deref().unwrap_or(""))
                };
                let shown = match cmd {
                    CameraCommand::Put { id, pose, intrinsics, depth_scale, roi, units } => {
                        let c = proto::Camera {
                            id,
                            pose: numbers("pose", &pose)?,
                            intrinsics: numbers("intrinsics", &intrinsics)?,
                            depth_scale: depth_scale.unwrap_or(0.0),
                            roi: numbers("roi", &roi)?,
                            units,
                            updated: String::new(),
                        };
                        camera_json(&client.put_camera(c).await?.into_inner())
                    }
                    CameraCommand::Get { id } => {
                        camera_json(&client.get_camera(proto::GetCameraRequest { id }).await?.into_inner())
                    }
                    CameraCommand::List => {
                        let r = client.list_cameras(proto::ListCamerasRequest {}).await?.into_inner();
                        serde_json::Value::Array(r.cameras.iter().map(camera_json).collect())
                    }
                    CameraCommand::Delete { id } => {
                        client.delete_camera(proto::DeleteCameraRequest { id: id.clone() }).await?;
                        serde_json::json!({"deleted": id})
                    }
                };
                println!("{}", serde_json::to_string_pretty(&shown)?);
            }
            ClientCommand::List => {
                let r = client.list_models(proto::ListModelsRequest {}).await?.into_inner();
                let all: Vec<_> = r.models.iter().map(info_json).collect();
                println!("{}", serde_json::to_string_pretty(&all)?);
            }
            ClientCommand::Get { id } => {
                let info = client.get_model(proto::GetModelRequest { id }).await?.into_inner();
                println!("{}", serde_json::to_string_pretty(&info_json(&info))?);
            }
            ClientCommand::Delete { id } => {
                client.delete_model(proto::DeleteModelRequest { id: id.clone() }).await?;
                println!("deleted {id}");
            }
        }
        Ok(())
    })
}

fn info_json(i: &proto::ModelInfo) -> serde_json::Value {
    let status = proto::ModelStatus::try_from(i.status).map_or("unknown", |s| match s {
        proto::ModelStatus::Pending => "pending",
        proto::ModelStatus::Ready => "ready",
        proto::ModelStatus::Failed => "failed",
        proto::ModelStatus::Unspecified => "unspecified",
    });
    serde_json::json!({
        "id": i.id, "version": i.version, "status": status, "error": i.error,
        "diameter_m": i.diameter_m, "voxel_size_m": i.voxel_size_m, "num_vertices": i.num_vertices,
        "num_faces": i.num_faces, "num_samples": i.num_samples, "feature_version": i.feature_version,
        "created": i.created, "pending_version": i.pending_version, "source_format": i.source_format,
        "units": i.units,
    })
}

fn camera_json(c: &proto::Camera) -> serde_json::Value {
    serde_json::json!({
        "id": c.id, "pose": c.pose, "intrinsics": c.intrinsics, "depth_scale": c.depth_scale, "roi": c.roi,
        "units": c.units, "updated": c.updated,
    })
}

fn response_json(r: &proto::RegisterResponse) -> serde_json::Value {
    let t = r.timing.unwrap_or_default();
    serde_json::json!({
        "instances": r.instances.iter().map(|i| {
            let c = i.center.unwrap_or_default();
            serde_json::json!({"pose": i.pose, "confidence": i.confidence, "center": [c.x, c.y, c.z], "inlier_ratio": i.inlier_ratio,
                "visibility": i.visibility, "occlusion": i.occlusion, "model_id": i.model_id})
        }).collect::<Vec<_>>(),
        "timing_ms": {"queue": t.queue_ms, "preprocess": t.preprocess_ms, "focus": t.focus_ms, "match": t.match_ms,
                      "refine": t.refine_ms, "total": t.total_ms},
        "model_id": r.model_id, "model_version": r.model_version, "frame": r.frame, "units": r.units,
        "dropped_points": r.dropped_points, "outside_roi_points": r.outside_roi_points, "warnings": r.warnings,
        "models": r.models.iter().map(|m| serde_json::json!({"id": m.id, "version": m.version})).collect::<Vec<_>>(),
        "camera": r.camera.as_ref().map(|c| serde_json::json!({"id": c.id, "updated": c.updated})),
    })
}
