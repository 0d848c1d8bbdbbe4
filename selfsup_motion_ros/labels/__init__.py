"""Cross-modality pseudo labels: optical flow, ego flow, the 2D->3D lift, static/dynamic masks, rigid pieces and
labelled windows (paper section 3 and its supplement). ROS-free; used by ``selfsup-motion label`` and the labeler node.
"""
