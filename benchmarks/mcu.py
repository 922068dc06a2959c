"""Bare-metal runs of a generated float controller on an emulated Cortex-M4F (QEMU ``mps2-an386``).

The image is built with ``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16``
from the generated ``NAME_casadi.c`` and ``NAME.c``, a test program, and a minimal startup
(:data:`STARTUP_C`: vector table, ``.data``/``.bss`` set-up, FPU enabled, ARM semihosting for output
and exit) with newlib's ``libc``/``libm`` (``memcpy``, ``memcmp``, the float libm functions) and
``--gc-sections``. It runs under ``qemu-system-arm -M mps2-an386 -icount shift=0`` (the virtual clock
advances 1 ns per instruction, so SysTick counts instructions: :func:`run` calibrates it on a loop of
known length). Output is semihosting ``SYS_WRITE0`` text on QEMU's stdout; the program ends with
``SYS_EXIT``.

Used by ``tests/test_codegen_mcu.py`` (recorded flight, injected faults) and by
:mod:`benchmarks.bench_codegen` (instructions per ``NAME_step``, stack).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

__all__ = ["LINKER_SCRIPT", "MCU_FLAGS", "QEMU", "STARTUP_C", "build_image", "missing_tools", "run"]

#: Compiler flags of the Cortex-M4F with its single-precision FPU (hard-float ABI).
MCU_FLAGS: tuple[str, ...] = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")

#: The emulator command (semihosting on, instruction-counting virtual clock, no serial/monitor).
QEMU: tuple[str, ...] = (
    "qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
    "-semihosting-config", "enable=on,target=native", "-icount", "shift=0",
)  # fmt: skip

#: Memory of the mps2-an386 board as QEMU models it: 4 MB SSRAM1 at 0 (code), SSRAM2/3 at 0x20000000.
LINKER_SCRIPT = """\
MEMORY { FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M
         RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 1M }
ENTRY(Reset_Handler)
_estack = ORIGIN(RAM) + LENGTH(RAM);
SECTIONS {
  .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
  .text : { *(.text*) *(.rodata*) . = ALIGN(4); } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  _sidata = LOADADDR(.data);
  .data : { _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
  .bss (NOLOAD) : { _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; } > RAM
  _end = .; end = .;
}
"""

#: Minimal startup and the semihosting/SysTick helpers the test programs use.
STARTUP_C = r"""
#include <stdint.h>
extern uint32_t _estack, _sidata, _sdata, _edata, _sbss, _ebss;
int main(void);
void Reset_Handler(void);
void mcu_exit(int code);

static int sh_call(int op, const void* arg) {
  register int r0 __asm__("r0") = op;
  register const void* r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}
void mcu_puts(const char* s) { (void)sh_call(0x04, s); }       /* SYS_WRITE0 */
void mcu_exit(int code) {                                       /* SYS_EXIT: 0 -> exit status 0, else 1 */
  (void)sh_call(0x18, (const void*)(uintptr_t)(code == 0 ? 0x20026u : 0x20024u));
  for (;;) {}
}
static void fault_handler(void) { mcu_puts("FAULT\n"); mcu_exit(3); }

__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
  (void (*)(void))(&_estack), Reset_Handler, fault_handler, fault_handler, fault_handler,
  fault_handler, fault_handler, 0, 0, 0, 0, fault_handler, fault_handler, 0, fault_handler, fault_handler};

#define SYST_CSR (*(volatile uint32_t*)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t*)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t*)0xE000E018u)
/* SysTick on the processor clock, free running (24 bit, counts down) */
uint32_t mcu_ticks(void) { return SYST_CVR; }
uint32_t mcu_elapsed(uint32_t start, uint32_t end) { return (start - end) & 0xFFFFFFu; }

/* a loop of exactly 2 * n instructions (subs; bne) to calibrate SysTick counts per instruction */
uint32_t mcu_calibrate(uint32_t n) {
  uint32_t a = mcu_ticks(), b;
  __asm__ volatile("1: subs %0, %0, #1\n bne 1b" : "+r"(n) : : "cc");
  b = mcu_ticks();
  return mcu_elapsed(a, b);
}

void Reset_Handler(void) {
  uint32_t *src = &_sidata, *dst = &_sdata;
  while (dst < &_edata) *dst++ = *src++;
  for (dst = &_sbss; dst < &_ebss; ++dst) *dst = 0;
  *(volatile uint32_t*)0xE000ED88u |= 0xFu << 20; /* CPACR: full access to CP10/CP11 (the FPU) */
  __asm__ volatile("dsb\n isb");
  SYST_RVR = 0xFFFFFFu;
  SYST_CVR = 0u;
  SYST_CSR = 0x5u; /* enable, processor clock, no interrupt */
  mcu_exit(main());
}
"""


def missing_tools() -> str | None:
    """None if arm-none-eabi-gcc, its newlib and qemu-system-arm are installed; else what is missing."""
    missing = [t for t in ("arm-none-eabi-gcc", "arm-none-eabi-nm", QEMU[0]) if shutil.which(t) is None]
    if missing:
        return "needs " + ", ".join(missing)
    probe = subprocess.run(
        ["arm-none-eabi-gcc", *MCU_FLAGS, "-print-file-name=libm.a"], capture_output=True, text=True
    ).stdout.strip()
    if not probe or probe == "libm.a" or not Path(probe).is_file():
        return "needs newlib for arm-none-eabi (libnewlib-arm-none-eabi)"
    return None


def build_image(gen, main_c: str, out: Path, *, opt: str = "-O2", stack_usage: bool = False) -> Path:
    """Cross-compile ``gen`` (a float :class:`~symheli.codegen.CodegenResult`) with ``main_c`` into ``out/fw.elf``.

    The generated files get the Makefile's warnings (``-Wall -Wextra -Werror -Wdouble-promotion``);
    raises ``subprocess.CalledProcessError`` (with the compiler's stderr) on a failure.
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "startup.c").write_text(STARTUP_C)
    (out / "main.c").write_text(main_c)
    (out / "fw.ld").write_text(LINKER_SCRIPT)
    base = ["arm-none-eabi-gcc", opt, *MCU_FLAGS, "-std=c99", "-ffunction-sections", "-fdata-sections"]
    warn = ["-Wall", "-Wextra", "-Werror", "-Wdouble-promotion"]
    objs = []
    for src, extra in (
        (gen.source, ["-Wno-unused-parameter"]),
        (gen.api_source, ["-Wpedantic", "-Wconversion", "-Wshadow"]),
        (out / "main.c", []),
        (out / "startup.c", []),
    ):
        obj = out / (Path(src).stem + ".o")
        cmd = [*base, *warn, *extra, *(["-fstack-usage"] if stack_usage else []), f"-I{gen.out_dir}", f"-I{out}", "-c",
               str(src), "-o", str(obj)]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        objs.append(str(obj))
    elf = out / "fw.elf"
    link = [*base, "-nostartfiles", "-T", str(out / "fw.ld"), "-Wl,--gc-sections", *objs, "-lm", "-lc", "-lgcc",
            "-o", str(elf)]  # fmt: skip
    subprocess.run(link, check=True, capture_output=True, text=True)
    return elf


def run(elf: Path, *, timeout: float = 300.0) -> list[str]:
    """Run ``elf`` under QEMU; the lines it printed (raises RuntimeError if it did not exit with status 0)."""
    proc = subprocess.run([*QEMU, "-kernel", str(elf)], capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"qemu exit {proc.returncode}: {proc.stdout[-500:]} {proc.stderr[-500:]}")
    return (proc.stdout + proc.stderr).splitlines()
