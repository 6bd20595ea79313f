"""Typed errors. Each message says what was wrong and what to do about it."""


# The system a NonFiniteStateError names when the value was found in the state a frame starts
# from: put there from outside the step (or by frames that ran with checks off).
FRAME_START = "frame start"
# The system named when the value was found in the State a frame's step left (the end-of-frame
# check pass, systems/checks.py); HETFLOW_DEBUG_CHECKS=1 checks after every system instead.
FRAME_STEP = "frame step"


class HetflowError(Exception):
    """Base of every error hetflow raises on purpose."""


class ParameterError(HetflowError, ValueError):
    """A parameter is out of its physical or numerical range (negative mass, h too small...)."""


class SizeLimitError(ParameterError):
    """A request would need more memory (or work) than its declared limit: refused before
    anything is allocated. The message gives the estimate, the limit and how to change it."""


class CFLError(ParameterError):
    """A time step is larger than the stability bound dt <= lambda*h/(c + |v|max)."""


class NonFiniteStateError(HetflowError, FloatingPointError):
    """A system produced NaN/inf or out-of-bound state; names the system, the table, the
    entity, the row (`index`) and the particle (its persistent id in the table, or for a
    rigid particle its number within its body). State found bad at the start of a frame
    (set from outside the step, or produced while checks were off) names FRAME_START as its
    system; found in what a frame's step left, FRAME_STEP (the debug checks,
    HETFLOW_DEBUG_CHECKS=1, name the system itself)."""

    def __init__(self, message, *, system=None, entity=None, index=None, frame=None,
                 table=None, particle=None):
        super().__init__(message)
        self.system = system
        self.entity = entity
        self.index = index
        self.frame = frame
        self.table = table
        self.particle = particle


class EntityLeftWorldError(HetflowError):
    """A body or fluid particle left the world's bounds (BoxContainer.world_min_m/max_m)
    while BoxContainer.on_leave_world is "error" (engine/bounds.py); names the entity, the
    fluid particle (None for a body), where it was and the frame."""

    def __init__(self, message, *, entity=None, particle=None, position_m=None, frame=None):
        super().__init__(message)
        self.entity = entity
        self.particle = particle
        self.position_m = position_m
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


class OutputError(HetflowError, OSError):
    """An output file cannot be written: the directory is missing or read-only, or the path
    is not a regular file (a device node, a directory) that hetflow would replace."""


class RecordingError(HetflowError, OSError):
    """A Rerun recording sink cannot be opened or written."""


class SceneError(HetflowError, ValueError):
    """An unknown scene name or invalid scene arguments."""


class SnapshotError(HetflowError, ValueError):
    """A snapshot cannot be written (a world with custom systems) or read (not a hetflow
    snapshot, another format version, missing or inconsistent arrays)."""


class SnapshotWarning(UserWarning):
    """world.save (or pickle) left out hooks that are code, not state: frame observers
    other than the event tracker (a Recorder, a callable), pre-frame hooks other than
    emitters, post-substep hooks other than the impulse meter. Attach them again after
    World.load."""
