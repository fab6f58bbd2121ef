/* Expected output of arith.nxc, one line per result, in order.
 * "C" lines are computed here by gcc with the C types that mean what NXC's do
 * (int = int16_t, long = int32_t, unsigned int = uint16_t, byte = uint8_t, float = float);
 * NUMTOSTRING's float format is printf("%.2f") with one or two trailing zeros dropped.
 * "FW" lines are the firmware's own definitions, written by hand (c_cmd.c, LEGO 1.29):
 * x/0 = 0, x%0 = x; comparisons are unsigned when either operand type is unsigned;
 * MOV truncates a float toward zero; SETOUT reads a float rounded half away from zero.
 * Build and run: tests/vm/make_expected.sh */
#include <stdio.h>
#include <stdint.h>
#include <string.h>
#include <math.h>

static void f(float x) {
  char b[40];
  size_t n;
  snprintf(b, sizeof b, "%.2f", x);
  n = strlen(b);
  if (b[n - 1] == '0') {
    if (b[n - 2] == '0') snprintf(b, sizeof b, "%.0f", x);
    else snprintf(b, sizeof b, "%.1f", x);
  }
  printf("C %s\n", b);
}

int main(void) {
  int16_t i16a = 32767, i16b = 1, i16m = -7, i16two = 2;
  int32_t i32a = 2147483647, i32b = 1, i32m = -1;
  uint16_t u16a = 65535, u16b = 7;
  uint8_t u8a = 255;
  float fa = 1.0f, fb = 3.0f, fneg = -12.9f, fpos = 2.5f, fbig = 123456.789f;
  printf("C %d\n", (int16_t)(i16a + i16b));
  printf("C %d\n", (int16_t)(i16a * i16two));
  printf("C %d\n", (int16_t)(i16m / i16two));
  printf("C %d\n", (int16_t)(i16m % i16two));
  printf("C %d\n", (int32_t)((uint32_t)i32a + (uint32_t)i32b));
  printf("C %d\n", (int32_t)((uint32_t)i32m * (uint32_t)i32a));
  printf("C %u\n", (uint16_t)(u16a + u16b));
  printf("C %u\n", (uint16_t)(u16a / u16b));
  printf("C %u\n", (uint16_t)(u16a % u16b));
  printf("C %u\n", (uint8_t)(u8a + i16b));
  printf("FW 0\n");   /* -7 / 0 */
  printf("FW -7\n");  /* -7 % 0 */
  printf("FW 1\n");   /* (long)-1 > (byte)0: unsigned compare */
  printf("FW 0\n");   /* (long)-1 > (int)0: signed compare */
  f(fa / fb);
  f(fb * fpos);
  f(fneg - fpos);
  f(fbig * fb);
  f(sqrtf(fpos));
  printf("FW -12\n"); /* MOV -12.9 into int */
  printf("FW 2\n");   /* MOV 2.5 into int */
  printf("FW -13\n"); /* SETOUT power -12.9 */
  printf("FW 3\n");   /* SETOUT power 2.5 */
  return 0;
}
