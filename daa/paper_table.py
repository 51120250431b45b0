"""The paper's Table 1, as reference figures (Kordabad et al., Table 1; also shared/docs/paper-table1.csv).

Key: (delay, sensor_errors, equipage) -> {logic: (ldwc_pct, nmac_pct, hmd_mean, hmd_sd, afd_mean, afd_sd)}
with logic "mpc_paper" (the paper's MPC) or "acasxu_caveat" (ACAS Xu evaluated in CAVEAT).
"""
from __future__ import annotations

_ROWS = """
auto,no,partial,acasxu_caveat,12.50,0.000,1905,162,4767,4605
auto,no,partial,mpc_paper,0.000,0.000,3339,9,2133,1205
quick,no,partial,acasxu_caveat,12.50,0.000,1923,173,4920,4603
quick,no,partial,mpc_paper,0.000,0.000,3327,35,2217,1042
slow,no,partial,acasxu_caveat,12.50,0.000,2048,330,5974,4496
slow,no,partial,mpc_paper,0.000,0.000,3217,122,2520,653
auto,no,all,acasxu_caveat,12.50,0.000,2357,267,12564,11847
auto,no,all,mpc_paper,0.000,0.000,3368,22,1763,1331
quick,no,all,acasxu_caveat,0.000,0.000,2183,117,12474,12026
quick,no,all,mpc_paper,0.000,0.000,3405,47,1867,1252
slow,no,all,acasxu_caveat,25.00,12.50,2292,1071,7544,2854
slow,no,all,mpc_paper,0.000,0.000,3932,322,2691,1231
auto,yes,partial,acasxu_caveat,27.00,29.25,2024,492,4979,4691
auto,yes,partial,mpc_paper,12.50,0.000,3347,56,2221,1194
quick,yes,partial,acasxu_caveat,29.25,0.000,2036,536,5300,4806
quick,yes,partial,mpc_paper,0.000,0.000,3327,72,2259,1044
slow,yes,partial,acasxu_caveat,50.63,0.250,1861,666,6244,5036
slow,yes,partial,mpc_paper,12.50,0.000,3210,184,2660,1082
auto,yes,all,acasxu_caveat,13.50,0.125,2235,476,12898,14352
auto,yes,all,mpc_paper,0.000,0.000,3367,56,1751,1255
quick,yes,all,acasxu_caveat,14.75,0.375,2196,526,12190,12873
quick,yes,all,mpc_paper,0.000,0.000,3393,63,1863,1146
slow,yes,all,acasxu_caveat,38.00,0.375,2134,729,10207,9376
slow,yes,all,mpc_paper,0.000,0.000,3962,286,2705,1225
stoch,no,partial,acasxu_caveat,15.00,0.000,1935,180,4971,4629
stoch,no,partial,mpc_paper,0.000,0.000,3296,114,2212,864
stoch,no,all,acasxu_caveat,10.63,0.250,2123,257,11227,13894
stoch,no,all,mpc_paper,0.000,0.000,3396,46,1879,1154
stoch,yes,partial,acasxu_caveat,31.25,0.000,1996,533,5289,4822
stoch,yes,partial,mpc_paper,0.000,0.000,3312,87,2150,683
stoch,yes,all,acasxu_caveat,16.50,0.125,2183,526,11981,12826
stoch,yes,all,mpc_paper,0.000,0.000,3531,209,1987,1230
"""

FIELDS = ("ldwc_pct", "nmac_pct", "hmd_mean", "hmd_sd", "afd_mean", "afd_sd")
PAPER: dict[tuple[str, bool, str], dict[str, dict[str, float]]] = {}
for _line in _ROWS.strip().splitlines():
    d, s, e, logic, *vals = _line.split(",")
    PAPER.setdefault((d, s == "yes", e), {})[logic] = dict(zip(FIELDS, map(float, vals)))

# The 16 rows in the paper's order: (delay, sensor_errors, equipage)
ROWS_ALL = [(d, s, e) for (d, s, e) in PAPER]
ROWS_DETERMINISTIC = [r for r in ROWS_ALL if r[0] != "stoch" and not r[1]]
