"""Case files: the typed sections (``schema``) and their reading and validation (``load``)."""

from pfemdem_fenicsx.case.load import (
    CaseError,
    apply_overrides,
    case_from_dict,
    load_case,
    parse_override,
    reference,
)
from pfemdem_fenicsx.case.schema import LIST_SECTIONS, SECTIONS, Case

__all__ = [
    "LIST_SECTIONS",
    "SECTIONS",
    "Case",
    "CaseError",
    "apply_overrides",
    "case_from_dict",
    "load_case",
    "parse_override",
    "reference",
]
