"""Every enumerated option of cdmp, in one place (the library, problem files and the CLI read these)."""

from __future__ import annotations

__all__ = ["SPATIAL_SCALINGS", "BASES", "ORIENTATION_TARGETS", "FIT_METHODS", "OBJECTIVES", "NLP_NORMS",
           "NLP_SOLVERS", "FILTERS", "CERTIFY_METHODS", "VERTEX_MODES", "ROBOT_NAMES", "ROBOT_PLACEMENTS",
           "TOOL_ORIENTATIONS", "GATINGS", "PRESETS", "ALIGNMENTS", "TAU_REFERENCES"]

#: ``DMPParams.spatial_scaling``: the paper's ``diag(g - p_0)``, the rotation-and-scale option, or none.
SPATIAL_SCALINGS = ("diagonal", "rotation", "none")
#: ``DMPParams.basis``: phase-gated normalised RBFs (convergent) or the paper's plain network.
BASES = ("normalized", "plain")
#: ``DMPParams.gating``: the forcing term gated by the phase ``x`` (the paper, Ijspeert et al.), or by
#: ``(x - x_e)/(1 - x_e)`` clipped at 0, ``x_e = exp(-alpha_x)``: no forcing from ``t = tau`` on.
GATINGS = ("phase", "finite")
#: ``DMPParams.tau_reference``: what the tau law divides ``|W e(t)|`` by: the demonstrated task
#: ``|W e_d|`` (the paper's eq. 21), or the larger of it and the task at the start ``|W e(0)|``.
TAU_REFERENCES = ("demonstration", "initial")
#: ``cdmp.fit(preset=...)`` / ``[dmp] preset``: cdmp's defaults (chosen on held-out demonstrations), or the paper.
PRESETS = ("cdmp", "paper")
#: ``DMPParams.orientation_target``: exact derivatives of ``e_o``, or the paper's eq. 28 (omega).
ORIENTATION_TARGETS = ("log", "omega")
#: ``cdmp.fit([demo, ...], align=...)``: temporal alignment of several demonstrations (cdmp.fitting.align).
ALIGNMENTS = ("dtw", "none")
#: ``cdmp.fit(method=...)``.
FIT_METHODS = ("lstsq", "gd", "nlp")
#: ``cdmp.fit(objective=...)`` (``lstsq`` only).
OBJECTIVES = ("forcing", "trajectory")
#: ``fit(method="nlp", nlp_options={"norm": ...})``: Euclidean norm bounds, or per-axis boxes.
NLP_NORMS = ("euclidean", "box")
#: ``fit(method="nlp", nlp_options={"solver": ...})``: QP for the linear part (auto), or IPOPT throughout.
NLP_SOLVERS = ("auto", "ipopt")
#: ``cdmp.Planner(filter=...)``.
FILTERS = ("qp", "temporal", "none")
#: ``cdmp.certify(method=...)``.
CERTIFY_METHODS = ("auto", "exact-vertex", "search", "sampling")
#: ``cdmp.certify(vertex_mode=...)``: the 8 displacement-corner pairs (exact), or all 64 vertex pairs.
VERTEX_MODES = ("displacement", "all")
#: ``cdmp.Robot.load(name)`` / ``[robot] name``: the arms of example-robot-data cdmp knows by name.
ROBOT_NAMES = ("panda", "ur5")
#: ``[robot] place`` of a problem file.
ROBOT_PLACEMENTS = ("none", "start", "middle")
#: ``[robot] tool_orientation`` of a problem file.
TOOL_ORIENTATIONS = ("keep", "home")
