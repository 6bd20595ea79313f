"""Typed errors. Each message says what was wrong and what to do about it."""


class HetflowError(Exception):
    """Base of every error hetflow raises on purpose."""


class ParameterError(HetflowError, ValueError):
    """A parameter is out of its physical or numerical range (negative mass, h too small...)."""


class CFLError(ParameterError):
    """A time step is larger than the stability bound dt <= lambda*h/(c + |v|max)."""


class NonFiniteStateError(HetflowError, FloatingPointError):
    """A system produced NaN/inf or out-of-bound state; names the system and the entity."""

    def __init__(self, message, *, system=None, entity=None, index=None, frame=None):
        super().__init__(message)
        self.system = system
        self.entity = entity
        self.index = index
        self.frame = frame


class BackendError(HetflowError, RuntimeError):
    """A backend was asked for that this machine cannot run (e.g. CUDA without a device)."""


class PlacementError(BackendError, ValueError):
    """Systems were placed on devices so that one would read state the other side's
    implementation does not produce (e.g. a CPU system after a CUDA one that skips it)."""


class CudaUnavailableError(BackendError):
    """CUDA was requested but no usable CUDA device/driver was found."""


class MeshError(HetflowError, ValueError):
    """A mesh is empty, not watertight, has NaN vertices or only degenerate faces."""


class AssetError(HetflowError, ValueError):
    """A particle asset file is missing fields, inconsistent or corrupt."""


class RecordingError(HetflowError, OSError):
    """A Rerun recording sink cannot be opened or written."""


class SceneError(HetflowError, ValueError):
    """An unknown scene name or invalid scene arguments."""
