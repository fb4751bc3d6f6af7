"""Stage 2, numeric (CasADi): SX translation, CasADi Functions with named inputs and outputs,
the compile cache and C code generation."""

from .._stage import stage_package

stage_package(__name__, {"NumericModel": "functions", "numeric_model": "functions",
                         "codegen": "c_code"})
