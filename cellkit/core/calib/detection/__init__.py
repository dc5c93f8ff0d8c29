"""Finding boards in images: the checkerboard cascade (detect, board_search), ChArUco (charuco), view quality."""
