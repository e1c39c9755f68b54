"""Run PPMStereo on one's own stereo video (``scripts/demo.py``), one concept per module:

- ``frames``: lazy readers of image folders, video files, side-by-side videos; pairing and checks;
- ``rectification``: the ORB check that a pair looks rectified;
- ``runner``: window-by-window inference over lazily read frames, at the input resolution;
- ``calibration``: JSON / Middlebury calibration, disparity -> depth;
- ``pointcloud``: back-projection and PLY files;
- ``disparity_files``: npy / pfm / png16 disparity files;
- ``visualize``: one fixed colour range, the mp4;
- ``exporter``: what goes into ``--out``;
- ``weights``: the checkpoint and what it was trained on;
- ``app``: the command line.

Nothing here is imported by the rest of the package.
"""
