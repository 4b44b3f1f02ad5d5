//! rapier3d simulation of the insertion task classes (paper section 5, Figure 5).
