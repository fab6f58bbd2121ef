/* Expected output of strings.nxc. NUMTOSTRING: integers with %d/%u; floats with %.2f and one
 * or two trailing zeros dropped, %.6g when beyond 9999999999999.99 or -999999999999.99
 * (c_cmd.c). The string and array operations are done here with C strings and arrays; the
 * firmware's rules for out-of-range subsets (an empty result) are written out.
 * Build and run: tests/vm/make_expected.sh */
#include <stdio.h>
#include <stdint.h>
#include <string.h>

static void f(float x) {
  char b[40];
  size_t n;
  if (x > 9999999999999.99f || x < -999999999999.99f) {
    printf("C %.6g\n", x);
    return;
  }
  snprintf(b, sizeof b, "%.2f", x);
  n = strlen(b);
  if (b[n - 1] == '0') {
    if (b[n - 2] == '0') snprintf(b, sizeof b, "%.0f", x);
    else snprintf(b, sizeof b, "%.1f", x);
  }
  printf("C %s\n", b);
}

/* C's view of SubStr(s, i, n): the part of s from i, at most n characters, empty past the end. */
static void substr(const char *s, size_t i, size_t n, char *out) {
  size_t len = strlen(s);
  if (i > len) { out[0] = 0; return; }
  if (n > len - i) n = len - i;
  memcpy(out, s + i, n);
  out[n] = 0;
}

int main(void) {
  float vals[] = {0.5f, 2.0f, -0.001f, 1.005f, 99.999f, 123.45f, -7.25f, 0.1f};
  float huge = 20000000000000.0f;
  int32_t l = -2147483647;
  uint32_t ul = 4000000000u;
  int16_t minint = -32768;
  char s[64], t[64];
  int16_t a[5], b[3], c[8];
  int i;
  for (i = 0; i < 8; i++) f(vals[i]);
  f(huge);
  printf("C %d\n", (int32_t)((uint32_t)l - 1u));
  printf("C %u\n", ul);
  printf("C %d\n", minint);
  snprintf(s, sizeof s, "%s %s", "hello", "world");
  printf("C %s\n", s);
  printf("C %zu\n", strlen(s));
  substr(s, 6, 3, t); printf("C %s\n", t);
  substr(s, 9, 10, t); printf("C %s\n", t);
  substr(s, 20, 2, t); printf("C %s|\n", t);
  printf("C %zu\n", strlen("hello"));  /* StrToByteArray drops the NUL */
  printf("C %d\n", "hello"[1]);
  for (i = 0; i < 5; i++) a[i] = 7;
  printf("C %d\n", 5);
  a[2] = -3;
  memcpy(b, a + 1, sizeof b);
  printf("C %d,%d,%d\n", b[0], b[1], b[2]);
  memcpy(c, b, sizeof b);
  memcpy(c + 3, a, sizeof a);
  printf("C %d\n", 8);
  printf("C %d\n", c[4] + c[7]);
  printf("C %d\n", 0);
  return 0;
}
