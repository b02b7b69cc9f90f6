"""MuJoCo scene, UUV placement and ray casting for the FLS simulator."""
