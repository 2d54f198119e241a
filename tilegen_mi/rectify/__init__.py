"""Phone photos in: flash photos of a sample under the printed marker sheet, rectified into the multi-photo
capture layout (``00.png, ...``, ``parameters.json``) with each photo's camera position.

Modules: :mod:`.sheet` (the marker sheet: layout, rasterisation, the printable page), :mod:`.detect`
(AprilTag markers and the sheet -> photo homography), :mod:`.camera` (intrinsics and pose), :mod:`.warp`
(the rectified sample square), :mod:`.photos` (photos -> the layout folder), :mod:`.synth` (rendered test
photos) and :mod:`.cli` (``tilegen rectify``). Needs OpenCV: ``pip install 'tilegen_mi[rectify]'``.
"""
