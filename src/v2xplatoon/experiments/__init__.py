"""The paper's experiments: two-vehicle (Table 3, Figs 4-6), platoon (Table 6), Fig 7."""
