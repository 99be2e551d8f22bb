#!/bin/busybox sh
# The VM's /init: mount, load the modules (tests/vm/run.sh put them in load order), mount the
# host share over 9p, run its guest.sh, power off.
/bin/busybox --install -s /bin
export PATH=/bin:/sbin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
mount -t tmpfs tmp /tmp
while read -r m; do
  case "$m" in
    # One capture device, webcam input (discrete sizes, like a UVC camera).
    vivid.ko) insmod "/lib/modules/$m" n_devs=1 node_types=0x1 input_types=0x0 ;;
    *) insmod "/lib/modules/$m" ;;
  esac || echo "insmod $m failed"
done < /modules.order
mount -t configfs none /sys/kernel/config
mount -t tracefs none /sys/kernel/tracing 2>/dev/null
mkdir -p /mnt/host
mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 host /mnt/host
sh /mnt/host/guest.sh > /mnt/host/guest.log 2>&1
sync
poweroff -f
