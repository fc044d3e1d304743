"""The face stage: facial motion -> the animated face model and its ARKit blendshape weights.

One stateful core for the animator node and ``facecap process`` (DESIGN.md, "one core, two
drivers"): on the first :class:`~facecap_common.stages.FacialMotion` it attaches the session's
markers to the face model from their neutral positions (paper section 5.1, :mod:`.attach`),
unless an attachment is given; then each frame is one :class:`~.animator.Animator` step (paper
section 5.2: RBF deformation, jaw rule, blinks) and one
:class:`~.blendshapes.BlendshapeSolver` step whose eyeBlink weights come from the animator's
eyelids, so the mesh and the weights blink together.
"""
from __future__ import annotations

from facecap_common.session import Session
from facecap_common.stages import Blendshapes, FaceMesh, FacialMotion

from .animator import Animator
from .attach import Attachment, attach_markers
from .blendshapes import ArkitBasis, BlendshapeSolver, arkit_basis, generic_basis
from .face_model import FaceModel, generic_model


class FaceStage:
    """``update(facial_motion) -> (FaceMesh, Blendshapes)``; ``attachment`` once started."""

    def __init__(self, session: Session, model: FaceModel | None = None,
                 attachment: Attachment | None = None, basis: ArkitBasis | None = None):
        self.session = session
        self.model = model if model is not None else generic_model()
        self.attachment = attachment
        # the generic model's ARKit basis is built once per process (generic_basis is cached)
        self._basis = basis if basis is not None else \
            (generic_basis() if model is None else None)
        self.animator: Animator | None = None
        self.solver: BlendshapeSolver | None = None

    def start(self, motion: FacialMotion) -> None:
        """Attach the markers (from ``motion``'s neutral positions, unless an attachment was
        given) and build the animator and the solver; ``update`` does it on its first frame
        when not called before (``facecap process`` calls it to time it apart)."""
        if self.attachment is None:
            regions = [m.region for m in self.session.markers]
            self.attachment = attach_markers(self.model, motion.neutral_m, regions,
                                             self.session.marker_names)
        self.animator = Animator(self.model, self.attachment, self.session.animation)
        basis = self._basis if self._basis is not None else arkit_basis(self.model)
        self.solver = BlendshapeSolver.for_markers(self.attachment, basis)

    def update(self, motion: FacialMotion) -> tuple[FaceMesh, Blendshapes]:
        if self.animator is None:
            self.start(motion)
        mesh = self.animator.update(motion)
        return mesh, self.solver.update(motion, blink=mesh.eye_closure)
