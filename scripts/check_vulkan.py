"""Exit 0 when SAPIEN can create a Vulkan render device (used by scripts/install.sh)."""

import sys


def main() -> int:
    try:
        import sapien

        device = sapien.render.get_device_summary()
        sapien.render.RenderSystem("cpu")  # raises when no Vulkan device exists
    except Exception as err:  # noqa: BLE001 - any failure means "no usable device"
        print(f"SAPIEN cannot create a Vulkan device: {err}", file=sys.stderr)
        return 1
    print(device)
    return 0


if __name__ == "__main__":
    sys.exit(main())
