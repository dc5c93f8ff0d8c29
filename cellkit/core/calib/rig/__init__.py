"""The rig calibration's stages (`stages`, `assessment`), its per-camera choices, bundle-adjustment passes and gates."""
