"""A typed client for the focusreg registration service (gRPC).

Upload a CAD model, wait until its features are ready, register scenes (numpy arrays, depth
images or files) and get every instance's pose as a numpy 4x4, in the units and frame asked
for. Errors are :class:`FocusregError` carrying the server's error ``kind``.
"""

from __future__ import annotations

import pathlib
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence, Union

import grpc
import numpy as np

from ._gen import registration_pb2 as pb
from ._gen import registration_pb2_grpc as pb_grpc

__all__ = ["Client", "FocusregError", "Instance", "Model", "Registration"]

CHUNK = 1 << 20
"""Bytes per streamed message (uploads and large scenes)."""

PathOrBytes = Union[str, pathlib.Path, bytes]


class FocusregError(Exception):
    """A failed call: the server's error kind (``invalid_argument``, ``not_found``, ...), the
    gRPC status code and the message."""

    def __init__(self, kind: str, code: grpc.StatusCode, message: str):
        super().__init__(f"{kind}: {message}")
        self.kind, self.code, self.message = kind, code, message


@dataclass
class Model:
    """A model of the registry (``ModelInfo``)."""

    id: str
    version: int
    status: str
    error: str
    diameter_m: float
    voxel_size_m: float
    units: str
    symmetries: list = field(default_factory=list)

    @property
    def ready(self) -> bool:
        return self.status == "ready"


@dataclass
class Instance:
    """One found instance: ``pose`` maps model coordinates (in the scene's units) to the output
    frame, as a 4x4 float64 array."""

    pose: np.ndarray
    confidence: float
    center: np.ndarray
    inlier_ratio: float
    visibility: float  # share of the model surface the scan shows
    occlusion: float  # share of its camera-facing surface other instances cover
    model_id: str  # the model it is an instance of (one of the request's)


@dataclass
class Registration:
    instances: list
    timing_ms: dict
    model_id: str
    model_version: int
    frame: str
    units: str
    warnings: list
    dropped_points: int
    outside_roi_points: int
    models: list  # (id, version) of every model of the request, in its order
    camera: Optional[tuple]  # (id, updated) of the named camera applied, or None


def _read(data: PathOrBytes) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    return pathlib.Path(data).read_bytes()


def _model(m: pb.ModelInfo) -> Model:
    return Model(
        id=m.id,
        version=m.version,
        status=pb.ModelStatus.Name(m.status).removeprefix("MODEL_STATUS_").lower(),
        error=m.error,
        diameter_m=m.diameter_m,
        voxel_size_m=m.voxel_size_m,
        units=m.units,
        symmetries=[np.array(t.matrix, dtype=np.float64).reshape(4, 4) for t in m.symmetries],
    )


def _registration(r: pb.RegisterResponse) -> Registration:
    t = r.timing
    return Registration(
        instances=[
            Instance(
                pose=np.array(i.pose, dtype=np.float64).reshape(4, 4),
                confidence=i.confidence,
                center=np.array([i.center.x, i.center.y, i.center.z]),
                inlier_ratio=i.inlier_ratio,
                visibility=i.visibility,
                occlusion=i.occlusion,
                model_id=i.model_id,
            )
            for i in r.instances
        ],
        timing_ms={"queue": t.queue_ms, "preprocess": t.preprocess_ms, "focus": t.focus_ms,
                   "match": t.match_ms, "refine": t.refine_ms, "total": t.total_ms},
        model_id=r.model_id,
        model_version=r.model_version,
        frame=r.frame,
        units=r.units,
        warnings=list(r.warnings),
        dropped_points=r.dropped_points,
        outside_roi_points=r.outside_roi_points,
        models=[(m.id, m.version) for m in r.models],
        camera=(r.camera.id, r.camera.updated) if r.HasField("camera") else None,
    )


class Client:
    """A connection to one focusreg server.

    ``address`` is ``host:port`` of the gRPC listener. With ``root_certificates`` (PEM bytes of
    the CA) the channel uses TLS; ``api_key`` is sent as ``authorization: Bearer``.
    """

    def __init__(self, address: str = "127.0.0.1:50051", api_key: Optional[str] = None,
                 root_certificates: Optional[bytes] = None, timeout: float = 60.0):
        options = [("grpc.max_receive_message_length", 256 << 20), ("grpc.max_send_message_length", 256 << 20)]
        if root_certificates is not None:
            creds = grpc.ssl_channel_credentials(root_certificates=root_certificates)
            self._channel = grpc.secure_channel(address, creds, options=options)
        else:
            self._channel = grpc.insecure_channel(address, options=options)
        self._stub = pb_grpc.RegistrationServiceStub(self._channel)
        self._metadata = [("authorization", f"Bearer {api_key}")] if api_key else []
        self.timeout = timeout

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def _call(self, method, request, timeout: Optional[float] = None):
        try:
            return method(request, timeout=timeout or self.timeout, metadata=self._metadata)
        except grpc.RpcError as e:  # every failure as one typed error
            kind = dict(e.trailing_metadata() or ()).get("focusreg-error-kind", "unknown")
            raise FocusregError(kind, e.code(), e.details()) from None

    # -- models ----------------------------------------------------------------------------

    def upload_model(self, model_id: str, data: PathOrBytes, units: str = "m", format: str = "",
                     wait: bool = True, timeout: float = 120.0) -> Model:
        """Uploads a CAD model (STL / OBJ / PLY mesh or a point cloud) as a new version of
        ``model_id``; with ``wait``, returns once it is ready (raises when it failed)."""
        body = _read(data)
        if not format and isinstance(data, (str, pathlib.Path)):
            format = pathlib.Path(data).suffix.lstrip(".").lower()
        header = pb.UploadModelChunk(header=pb.UploadHeader(id=model_id, format=format, units=units))
        chunks = [header] + [pb.UploadModelChunk(data=body[i:i + CHUNK]) for i in range(0, len(body), CHUNK)]
        info = _model(self._call(self._stub.UploadModel, iter(chunks)))
        return self.wait_ready(model_id, timeout) if wait else info

    def wait_ready(self, model_id: str, timeout: float = 120.0, poll: float = 0.2) -> Model:
        """Polls until the model's newest version is ready; raises FocusregError when its
        preparation failed, TimeoutError after ``timeout`` seconds."""
        end = time.monotonic() + timeout
        while True:
            raw = self._call(self._stub.GetModel, pb.GetModelRequest(id=model_id))
            m = _model(raw)
            newest_pending = raw.HasField("pending_version") and not raw.error
            if m.status == "failed" or raw.error:
                raise FocusregError("failed", grpc.StatusCode.FAILED_PRECONDITION, m.error or "preparation failed")
            if m.ready and not newest_pending:
                return m
            if time.monotonic() > end:
                raise TimeoutError(f"model {model_id} not ready after {timeout} s ({m.status})")
            time.sleep(poll)

    def get_model(self, model_id: str) -> Model:
        return _model(self._call(self._stub.GetModel, pb.GetModelRequest(id=model_id)))

    def models(self) -> list:
        return [_model(m) for m in self._call(self._stub.ListModels, pb.ListModelsRequest()).models]

    def delete_model(self, model_id: str) -> bool:
        return self._call(self._stub.DeleteModel, pb.DeleteModelRequest(id=model_id)).deleted

    def info(self) -> pb.ServerInfo:
        """Version, loaded networks and what ``auto`` runs on this server."""
        return self._call(self._stub.GetInfo, pb.GetInfoRequest())

    # -- named cameras -----------------------------------------------------------------------

    def put_camera(self, camera_id: str, pose: Optional[np.ndarray] = None,
                   intrinsics: Optional[Sequence[float]] = None, depth_scale: float = 0.0,
                   roi: Optional[Sequence[float]] = None, units: str = "") -> pb.Camera:
        """Stores (replacing) camera ``camera_id``: ``pose`` (4x4, camera -> robot base,
        translation in ``units``), depth ``intrinsics`` (fx, fy, cx, cy) and ``depth_scale``
        (metres per count), ``roi`` in the output frame. Needs an admin key."""
        c = pb.Camera(id=camera_id, depth_scale=depth_scale, units=units)
        if pose is not None:
            c.pose.extend(np.asarray(pose, dtype=np.float64).reshape(16).tolist())
        if intrinsics is not None:
            c.intrinsics.extend([float(v) for v in intrinsics])
        if roi is not None:
            c.roi.extend([float(v) for v in roi])
        return self._call(self._stub.PutCamera, c)

    def get_camera(self, camera_id: str) -> pb.Camera:
        return self._call(self._stub.GetCamera, pb.GetCameraRequest(id=camera_id))

    def delete_camera(self, camera_id: str) -> bool:
        return self._call(self._stub.DeleteCamera, pb.DeleteCameraRequest(id=camera_id)).deleted

    # -- registration ----------------------------------------------------------------------

    def register(self, model_id: Union[str, Sequence[str]], points: Optional[np.ndarray] = None, file: Optional[PathOrBytes] = None,
                 depth: Optional[np.ndarray] = None, depth_png: Optional[PathOrBytes] = None,
                 intrinsics: Optional[Sequence[float]] = None, depth_scale: float = 0.0,
                 units: str = "m", camera_pose: Optional[np.ndarray] = None,
                 roi: Optional[Sequence[float]] = None, sort: str = "", max_instances: int = 0,
                 camera: str = "",
                 min_confidence: Optional[float] = None, timeout: Optional[float] = None) -> Registration:
        """Registers one scene against ``model_id`` (or a list of ids: several parts in one
        scene, each instance naming its ``model_id``): exactly one of ``points`` (an (N, 3) array,
        camera frame, ``units``), ``file`` (PLY / PCD / XYZ), ``depth`` (an (H, W) array of
        counts or depths; ``intrinsics`` = fx, fy, cx, cy) or ``depth_png`` (a 16-bit PNG).
        ``depth_scale`` is metres per count (0: millimetre counts). ``camera_pose`` (4x4,
        camera -> robot base) returns poses in the base frame; ``roi`` is
        ``[xmin, ymin, zmin, xmax, ymax, zmax]`` in the output frame; ``sort`` is
        ``confidence`` or ``height``. ``camera`` names a camera stored with :meth:`put_camera`:
        its pose, ROI, intrinsics, depth scale and units apply where this call gives none."""
        given = [x is not None for x in (points, file, depth, depth_png)]
        if sum(given) != 1:
            raise ValueError("give exactly one of points, file, depth or depth_png")
        options = pb.RegisterOptions(units=units, sort=sort, max_instances=max_instances, camera=camera)
        if min_confidence is not None:
            options.min_confidence = min_confidence
        if camera_pose is not None:
            options.camera_pose.extend(np.asarray(camera_pose, dtype=np.float64).reshape(16).tolist())
        if roi is not None:
            options.roi.extend([float(v) for v in roi])
        if points is not None:
            pts = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
            encoding, body = pb.SCENE_ENCODING_XYZ_F32, pts.tobytes()
        elif file is not None:
            encoding, body = pb.SCENE_ENCODING_FILE, _read(file)
        else:
            if intrinsics is None:
                raise ValueError("a depth image needs intrinsics (fx, fy, cx, cy)")
            image = pb.DepthImage(intrinsics=[float(v) for v in intrinsics], depth_scale=depth_scale)
            if depth is not None:
                d = np.asarray(depth)
                if d.ndim != 2:
                    raise ValueError(f"a depth image is (H, W), got shape {d.shape}")
                image.height, image.width = d.shape
                encoding, body = pb.SCENE_ENCODING_DEPTH_F32, np.ascontiguousarray(d, dtype="<f4").tobytes()
            else:
                encoding, body = pb.SCENE_ENCODING_DEPTH_PNG, _read(depth_png)
            options.depth.CopyFrom(image)
        ids = [model_id] if isinstance(model_id, str) else list(model_id)
        header = pb.RegisterChunk(header=pb.RegisterHeader(model_ids=ids, encoding=encoding, options=options))
        chunks = [header] + [pb.RegisterChunk(data=body[i:i + CHUNK]) for i in range(0, len(body), CHUNK)]
        return _registration(self._call(self._stub.RegisterStream, iter(chunks), timeout))
