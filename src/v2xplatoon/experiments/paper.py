"""The paper's published numbers (Lei et al. 2022, Tables 3 and 6), for side-by-side tables.

Note on "Std Error": for every row but one it equals the sample standard
deviation across the 5 runs (ddof = 1); for P3 in Table 3 the printed 0.0105
is the population value (ddof = 0; the sample value is 0.0117).
"""

from __future__ import annotations

TABLE3: dict[str, tuple[float, ...]] = {
    # Run 1..5, Max, Average, Std Error
    "P1": (-1.9263, -1.9104, -1.9870, -1.9310, -1.8949, -1.8949, -1.9299, 0.0349),
    "P2": (-1.9067, -1.8806, -1.9222, -1.8885, -1.9401, -1.8806, -1.9076, 0.0243),
    "P3": (-1.8971, -1.8730, -1.8964, -1.8794, -1.8751, -1.8730, -1.8842, 0.0105),
}
"""Paper Table 3 (two-vehicle, FH-DDPG)."""

TABLE6: dict[str, tuple[float, ...]] = {
    "P4": (-0.1177, -0.1115, -0.1111, -0.1231, -0.1262, -0.1111, -0.1179, 0.0068),
    "PF2": (-0.1135, -0.1159, -0.1192, -0.1307, -0.1129, -0.1129, -0.1184, 0.0073),
    "PLF": (-0.1172, -0.1131, -0.1179, -0.1175, -0.1104, -0.1104, -0.1152, 0.0033),
    "TPF": (-0.1071, -0.1080, -0.1116, -0.1102, -0.1068, -0.1068, -0.1087, 0.0021),
    "TPLF": (-0.1110, -0.1101, -0.1123, -0.1172, -0.1090, -0.1090, -0.1119, 0.0032),
    "P5": (-0.1060, -0.1024, -0.1032, -0.1064, -0.1022, -0.1022, -0.1040, 0.0020),
    "P6": (-0.1086, -0.1048, -0.1065, -0.1106, -0.1104, -0.1048, -0.1082, 0.0025),
}
"""Paper Table 6 (platoon, vehicle 4, FH-DDPG)."""

PAPER_RANKING_TABLE6 = ("P5", "TPF", "TPLF", "PLF", "P4", "PF2")
"""The paper's ranking by average (best first); also P5 > P6."""

COLUMNS = ("run1", "run2", "run3", "run4", "run5", "max", "average", "std_error")
"""Column keys of the tables above."""
