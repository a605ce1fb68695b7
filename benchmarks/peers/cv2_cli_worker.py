"""cv2.Stitcher as a user's script would run it: read the images, stitch, write the JPEG.

Usage: ``python cv2_cli_worker.py OUT.jpg IMAGE...``; prints one JSON line (included images, status).
Run as a fresh process by ``python -m benchmarks pipeline --cli``, so its wall time includes starting
Python and importing cv2, as the stitcher command's does.
"""

import json
import sys

import cv2


def main(argv):
    out, files = argv[0], argv[1:]
    images = [cv2.imread(f, cv2.IMREAD_COLOR) for f in files]
    st = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
    status, pano = st.stitch(images)
    if status != cv2.Stitcher_OK:
        print(json.dumps({"ok": False, "included": 0, "error": f"status {status}"}))
        return 1
    cv2.imwrite(out, pano)
    print(json.dumps({"ok": True, "included": len(st.component())}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
