/* aemc_mcu_codec: protocol v1 cmd decoder and meas encoder in C99 (see aemc_mcu_codec.h). The
 * rules and their order follow the C++ codec (proto/src/codec.cpp) as python/aemc_plant/codec.py
 * restates them: size, JSON text, object, v, unknown fields, then the fields in the order of
 * docs/protocol.md. */
#include "aemc_mcu_codec.h"

#include <float.h>

#define BAD ((size_t)-1)

typedef struct ctx {
  const unsigned char* p;
  size_t n;
  aemc_mcu_reject reason; /* of the text pass */
} ctx;

/* ---- JSON text: one validating pass ---- */

static int is_digit(unsigned c) { return c >= '0' && c <= '9'; }

static size_t skip_ws(const ctx* c, size_t i) {
  while (i < c->n && (c->p[i] == ' ' || c->p[i] == '\t' || c->p[i] == '\n' || c->p[i] == '\r')) {
    ++i;
  }
  return i;
}

static long hex4(const ctx* c, size_t i) {
  long v = 0;
  size_t k;
  if (i + 4 > c->n) return -1;
  for (k = 0; k < 4; ++k) {
    const unsigned h = c->p[i + k];
    v <<= 4;
    if (h >= '0' && h <= '9') {
      v |= (long)(h - '0');
    } else if (h >= 'a' && h <= 'f') {
      v |= (long)(h - 'a' + 10);
    } else if (h >= 'A' && h <= 'F') {
      v |= (long)(h - 'A' + 10);
    } else {
      return -1;
    }
  }
  return v;
}

/* Length of the valid UTF-8 sequence at i (RFC 3629: no overlongs, no surrogates), 0 if none. */
static size_t utf8_len(const ctx* c, size_t i) {
  const unsigned b = c->p[i];
  unsigned lo = 0x80, hi = 0xBF;
  size_t len, k;
  if (b >= 0xC2 && b <= 0xDF) {
    len = 2;
  } else if (b >= 0xE0 && b <= 0xEF) {
    len = 3;
    if (b == 0xE0) lo = 0xA0;
    if (b == 0xED) hi = 0x9F;
  } else if (b >= 0xF0 && b <= 0xF4) {
    len = 4;
    if (b == 0xF0) lo = 0x90;
    if (b == 0xF4) hi = 0x8F;
  } else {
    return 0;
  }
  if (i + len > c->n) return 0;
  for (k = 1; k < len; ++k) {
    const unsigned x = c->p[i + k];
    if (x < (k == 1 ? lo : 0x80) || x > (k == 1 ? hi : 0xBF)) return 0;
  }
  return len;
}

/* The string at i (c->p[i] == '"'): index after its closing quote, or BAD. */
static size_t scan_string(const ctx* c, size_t i) {
  ++i;
  while (i < c->n) {
    const unsigned b = c->p[i];
    if (b == '"') return i + 1;
    if (b < 0x20) return BAD;
    if (b == '\\') {
      unsigned e;
      if (++i >= c->n) return BAD;
      e = c->p[i];
      if (e == 'u') {
        const long cp = hex4(c, i + 1);
        if (cp < 0) return BAD;
        i += 5;
        if (cp >= 0xD800 && cp <= 0xDBFF) { /* a high surrogate needs its low one */
          long low;
          if (i + 1 >= c->n || c->p[i] != '\\' || c->p[i + 1] != 'u') return BAD;
          low = hex4(c, i + 2);
          if (low < 0xDC00 || low > 0xDFFF) return BAD;
          i += 6;
        } else if (cp >= 0xDC00 && cp <= 0xDFFF) {
          return BAD;
        }
      } else if (e == '"' || e == '\\' || e == '/' || e == 'b' || e == 'f' || e == 'n' ||
                 e == 'r' || e == 't') {
        ++i;
      } else {
        return BAD;
      }
    } else if (b < 0x80) {
      ++i;
    } else {
      const size_t len = utf8_len(c, i);
      if (len == 0) return BAD;
      i += len;
    }
  }
  return BAD;
}

/* The next code point of a validated string at *i (inside the quotes), -1 at the closing quote. */
static long next_cp(const ctx* c, size_t* i) {
  const unsigned b = c->p[*i];
  long cp;
  if (b == '"') return -1;
  if (b == '\\') {
    const unsigned e = c->p[*i + 1];
    *i += 2;
    switch (e) {
      case 'b':
        return 8;
      case 'f':
        return 12;
      case 'n':
        return 10;
      case 'r':
        return 13;
      case 't':
        return 9;
      case 'u':
        cp = hex4(c, *i);
        *i += 4;
        if (cp >= 0xD800 && cp <= 0xDBFF) {
          const long low = hex4(c, *i + 2);
          *i += 6;
          cp = 0x10000 + ((cp - 0xD800) << 10) + (low - 0xDC00);
        }
        return cp;
      default:
        return (long)e; /* " \ / */
    }
  }
  if (b < 0x80) {
    ++*i;
    return (long)b;
  } else {
    const size_t len = utf8_len(c, *i);
    size_t k;
    cp = (long)(b & (len == 2 ? 0x1F : len == 3 ? 0x0F : 0x07));
    for (k = 1; k < len; ++k) cp = (cp << 6) | (long)(c->p[*i + k] & 0x3F);
    *i += len;
    return cp;
  }
}

/* Compares two validated strings (at their opening quotes) by code points: <0, 0, >0. */
static int key_cmp(const ctx* c, size_t a, size_t b) {
  ++a;
  ++b;
  for (;;) {
    const long x = next_cp(c, &a), y = next_cp(c, &b);
    if (x != y) return x < y ? -1 : 1;
    if (x < 0) return 0;
  }
}

/* Whether the validated string at i (opening quote) is the ASCII text name. */
static int key_is(const ctx* c, size_t i, const char* name) {
  ++i;
  for (;; ++name) {
    const long x = next_cp(c, &i);
    if (x < 0) return *name == '\0';
    if (*name == '\0' || x != (long)(unsigned char)*name) return 0;
  }
}

/* The end of the validated value at i. */
static size_t skip_value(const ctx* c, size_t i) {
  size_t depth = 0;
  do {
    const unsigned b = c->p[i];
    if (b == '"') {
      i = scan_string(c, i);
      continue;
    }
    if (b == '{' || b == '[') ++depth;
    if (b == '}' || b == ']') --depth;
    ++i;
    if (depth == 0 && b != '{' && b != '[' && b != '}' && b != ']') {
      /* a scalar: up to the next delimiter */
      while (i < c->n && c->p[i] != ',' && c->p[i] != '}' && c->p[i] != ']' && c->p[i] != ' ' &&
             c->p[i] != '\t' && c->p[i] != '\n' && c->p[i] != '\r') {
        ++i;
      }
    }
  } while (depth > 0);
  return i;
}

/* Members of a validated object: *i starts at its '{'; each call gives the next key's and
 * value's positions, 0 at the end. */
static int next_member(const ctx* c, size_t* i, size_t* key, size_t* value) {
  size_t k = skip_ws(c, *i + 1); /* after '{' or the previous value's ',' */
  if (c->p[*i] != '{' && c->p[*i] != ',') return 0;
  if (c->p[k] == '}') return 0;
  *key = k;
  k = skip_ws(c, scan_string(c, k));
  *value = skip_ws(c, k + 1); /* after ':' */
  *i = skip_ws(c, skip_value(c, *value));
  return 1;
}

/* The largest finite double rounded up: 2^1024 - 2^970, the midpoint between DBL_MAX and 2^1024;
 * a decimal at or above it is infinite in IEEE double (round half to even). */
static const char kHalfwayPastMax[] =
    "17976931348623158079372897140530341507993413271003782693617377898044496829276475094664901797"
    "75872070963302864166928879109465555478519404026306574886715058206819089020007083836762738548"
    "45817711531764475730270069855571366959622842914819860834936475292719074168444365510704342711"
    "559699508093042880177904174497792";

typedef struct number {
  int negative, integer_literal, fits; /* fits: an integer literal inside [-2^63, 2^64) */
  uint64_t magnitude;                  /* when fits */
  size_t int_start, int_end, frac_start, frac_end;
  long exp10; /* the literal's exponent, saturated */
} number;

/* Parses the number grammar at i into *num; returns the end, or BAD. */
static size_t scan_number(const ctx* c, size_t i, number* num) {
  num->negative = 0;
  num->exp10 = 0;
  if (i < c->n && c->p[i] == '-') {
    num->negative = 1;
    ++i;
  }
  num->int_start = i;
  if (i >= c->n || !is_digit(c->p[i])) return BAD;
  if (c->p[i] == '0') {
    ++i;
  } else {
    while (i < c->n && is_digit(c->p[i])) ++i;
  }
  num->int_end = num->frac_start = num->frac_end = i;
  num->integer_literal = 1;
  if (i < c->n && c->p[i] == '.') {
    num->integer_literal = 0;
    num->frac_start = ++i;
    if (i >= c->n || !is_digit(c->p[i])) return BAD;
    while (i < c->n && is_digit(c->p[i])) ++i;
    num->frac_end = i;
  }
  if (i < c->n && (c->p[i] == 'e' || c->p[i] == 'E')) {
    int neg = 0;
    num->integer_literal = 0;
    ++i;
    if (i < c->n && (c->p[i] == '+' || c->p[i] == '-')) neg = c->p[i++] == '-';
    if (i >= c->n || !is_digit(c->p[i])) return BAD;
    while (i < c->n && is_digit(c->p[i])) {
      if (num->exp10 < 100000000L) num->exp10 = num->exp10 * 10 + (long)(c->p[i] - '0');
      ++i;
    }
    if (neg) num->exp10 = -num->exp10;
  }
  num->fits = 0;
  num->magnitude = 0;
  if (num->integer_literal) {
    size_t k;
    uint64_t m = 0;
    num->fits = 1;
    for (k = num->int_start; k < num->int_end; ++k) {
      const unsigned d = c->p[k] - '0';
      if (m > (UINT64_MAX - d) / 10) {
        num->fits = 0;
        break;
      }
      m = m * 10 + d;
    }
    if (num->fits && num->negative && m > (uint64_t)1 << 63) num->fits = 0;
    num->magnitude = m;
  }
  return i;
}

/* Digit k of the literal's digits (integer part then fraction), '0' past the end. */
static unsigned digit_at(const ctx* c, const number* num, size_t k) {
  const size_t int_len = num->int_end - num->int_start;
  if (k < int_len) return c->p[num->int_start + k];
  k -= int_len;
  if (k < num->frac_end - num->frac_start) return c->p[num->frac_start + k];
  return '0';
}

/* Whether the literal's magnitude rounds to infinity as an IEEE double, decided exactly. */
static int overflows_double(const ctx* c, const number* num) {
  const size_t len = (num->int_end - num->int_start) + (num->frac_end - num->frac_start);
  const size_t mid_len = sizeof kHalfwayPastMax - 1;
  size_t first = 0, j;
  long x;
  while (first < len && digit_at(c, num, first) == '0') ++first;
  if (first == len) return 0; /* zero */
  /* value = 0.d_first d_first+1 ... x 10^x */
  x = (long)(num->int_end - num->int_start) - (long)first + num->exp10;
  if (x != (long)mid_len) return x > (long)mid_len;
  for (j = 0; first + j < len || j < mid_len; ++j) {
    const unsigned a = digit_at(c, num, first + j);
    const unsigned b = j < mid_len ? (unsigned char)kHalfwayPastMax[j] : '0';
    if (a != b) return a > b;
  }
  return 1; /* exactly halfway: to even, i.e. infinity */
}

static const double kPow10[] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,
                                1e8,  1e9,  1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
                                1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};
static const double kPow10Big[] = {1e1, 1e2, 1e4, 1e8, 1e16, 1e32, 1e64, 1e128, 1e256};

/* 10^e for 0 <= e <= 308 (exact up to 22, a few ulps beyond). */
static double pow10_of(long e) {
  double r = 1;
  size_t k;
  if (e <= 22) return kPow10[e];
  for (k = 0; e != 0 && k < sizeof kPow10Big / sizeof kPow10Big[0]; ++k, e >>= 1) {
    if (e & 1) r *= kPow10Big[k];
  }
  return r;
}

/* The literal's value (finite: overflows_double() said no). */
static double number_value(const ctx* c, const number* num) {
  const size_t int_len = num->int_end - num->int_start;
  const size_t len = int_len + (num->frac_end - num->frac_start);
  uint64_t m = 0;
  int taken = 0;
  long e = num->exp10;
  size_t k;
  double r;
  if (num->fits) {
    r = (double)num->magnitude;
    return num->negative ? -r : r;
  }
  for (k = 0; k < len; ++k) {
    const unsigned d = digit_at(c, num, k) - '0';
    if (m == 0 && d == 0) {
      if (k >= int_len) --e; /* a leading zero of the fraction */
    } else if (taken < 19) {
      m = m * 10 + d;
      ++taken;
      if (k >= int_len) --e;
    } else if (k < int_len) {
      ++e; /* an integer digit beyond the 19 kept */
    }
  }
  r = (double)m;
  if (m == 0) {
    r = 0;
  } else if (e >= 0) {
    if (e > 308 + 19) e = 308 + 19;
    while (e > 308) {
      r *= 10;
      --e;
    }
    r *= pow10_of(e);
    if (r > DBL_MAX) r = DBL_MAX; /* below the halfway point, as checked */
  } else {
    while (e < -308) {
      r /= 1e308;
      e += 308;
      if (r == 0) break;
    }
    r /= pow10_of(-e);
  }
  return num->negative ? -r : r;
}

/* The value at i (depth: containers around it); returns its end or BAD with c->reason set. */
static size_t scan_value(ctx* c, size_t i, int depth) {
  unsigned b;
  i = skip_ws(c, i);
  if (i >= c->n) {
    c->reason = AEMC_MCU_MALFORMED_JSON;
    return BAD;
  }
  b = c->p[i];
  if (b == '{' || b == '[') {
    const size_t open = i;
    if (depth + 1 > AEMC_MCU_JSON_MAX_DEPTH) {
      c->reason = AEMC_MCU_MALFORMED_JSON;
      return BAD;
    }
    i = skip_ws(c, i + 1);
    if (i < c->n && c->p[i] == (b == '{' ? '}' : ']')) return i + 1;
    for (;;) {
      if (b == '{') {
        size_t key_end, walk = open, prev_key, prev_value;
        if (i >= c->n || c->p[i] != '"' || (key_end = scan_string(c, i)) == BAD) {
          c->reason = AEMC_MCU_MALFORMED_JSON;
          return BAD;
        }
        /* A duplicate of an earlier key of this object (compared decoded); the members before
         * this key are validated, this one's value not yet. */
        while (skip_ws(c, walk + 1) < i && next_member(c, &walk, &prev_key, &prev_value)) {
          if (key_cmp(c, prev_key, i) == 0) {
            c->reason = AEMC_MCU_MALFORMED_JSON;
            return BAD;
          }
        }
        i = skip_ws(c, key_end);
        if (i >= c->n || c->p[i] != ':') {
          c->reason = AEMC_MCU_MALFORMED_JSON;
          return BAD;
        }
        ++i;
      }
      i = scan_value(c, i, depth + 1);
      if (i == BAD) return BAD;
      i = skip_ws(c, i);
      if (i < c->n && c->p[i] == ',') {
        i = skip_ws(c, i + 1);
        continue;
      }
      if (i < c->n && c->p[i] == (b == '{' ? '}' : ']')) return i + 1;
      c->reason = AEMC_MCU_MALFORMED_JSON;
      return BAD;
    }
  }
  if (b == '"') {
    i = scan_string(c, i);
    if (i == BAD) c->reason = AEMC_MCU_MALFORMED_JSON;
    return i;
  }
  if (b == 't' || b == 'f' || b == 'n') {
    const char* word = b == 't' ? "true" : b == 'f' ? "false" : "null";
    for (; *word != '\0'; ++word, ++i) {
      if (i >= c->n || c->p[i] != (unsigned char)*word) {
        c->reason = AEMC_MCU_MALFORMED_JSON;
        return BAD;
      }
    }
    return i;
  }
  {
    number num;
    i = scan_number(c, i, &num);
    if (i == BAD) {
      c->reason = AEMC_MCU_MALFORMED_JSON;
      return BAD;
    }
    if (overflows_double(c, &num)) {
      c->reason = AEMC_MCU_NON_FINITE;
      return BAD;
    }
    return i;
  }
}

/* ---- fields ---- */

typedef struct path {
  char text[48];
  size_t len;
} path;

static void path_add(path* p, const char* s) {
  while (*s != '\0' && p->len + 1 < sizeof p->text) p->text[p->len++] = *s++;
  p->text[p->len] = '\0';
}

static void path_add_index(path* p, size_t k) {
  char digits[24];
  size_t n = 0;
  path_add(p, "[");
  do {
    digits[n++] = (char)('0' + k % 10);
    k /= 10;
  } while (k != 0);
  while (n > 0 && p->len + 1 < sizeof p->text) p->text[p->len++] = digits[--n];
  p->text[p->len] = '\0';
  path_add(p, "]");
}

static path path_of(const char* s) {
  path p;
  p.len = 0;
  p.text[0] = '\0';
  path_add(&p, s);
  return p;
}

typedef struct decoder {
  ctx c;
  aemc_mcu_decode_error* err;
} decoder;

static aemc_mcu_reject fail(decoder* d, aemc_mcu_reject r, const path* at) {
  if (d->err != NULL) {
    size_t k;
    d->err->reason = r;
    for (k = 0; at != NULL && k < at->len && k + 1 < sizeof d->err->field; ++k) {
      d->err->field[k] = at->text[k];
    }
    d->err->field[k] = '\0';
  }
  return r;
}

/* The member `name` of the validated object at obj, or BAD. */
static size_t member(const decoder* d, size_t obj, const char* name) {
  size_t walk = obj, key, value;
  while (next_member(&d->c, &walk, &key, &value)) {
    if (key_is(&d->c, key, name)) return value;
  }
  return BAD;
}

/* Unknown fields: the first one in code point order, as the C++ codec reports it. */
static aemc_mcu_reject check_keys(decoder* d, size_t obj, const char* prefix,
                                  const char* const* allowed, size_t n_allowed) {
  size_t walk = obj, key, value, worst = BAD, k;
  while (next_member(&d->c, &walk, &key, &value)) {
    int known = 0;
    for (k = 0; k < n_allowed && !known; ++k) known = key_is(&d->c, key, allowed[k]);
    if (!known && (worst == BAD || key_cmp(&d->c, key, worst) < 0)) worst = key;
  }
  if (worst != BAD) {
    path p = path_of(prefix);
    size_t i = worst + 1;
    long cp;
    char one[2] = {0, 0};
    if (p.len > 0) path_add(&p, ".");
    while ((cp = next_cp(&d->c, &i)) >= 0) {
      if (cp >= 0x20 && cp < 0x7F) {
        one[0] = (char)cp;
        path_add(&p, one);
      } else { /* its UTF-8 bytes as \xNN, as the C++ codec writes them */
        unsigned char bytes[4];
        size_t nb = 0, b;
        if (cp < 0x80) {
          bytes[nb++] = (unsigned char)cp;
        } else if (cp < 0x800) {
          bytes[nb++] = (unsigned char)(0xC0 | (cp >> 6));
          bytes[nb++] = (unsigned char)(0x80 | (cp & 0x3F));
        } else if (cp < 0x10000) {
          bytes[nb++] = (unsigned char)(0xE0 | (cp >> 12));
          bytes[nb++] = (unsigned char)(0x80 | ((cp >> 6) & 0x3F));
          bytes[nb++] = (unsigned char)(0x80 | (cp & 0x3F));
        } else {
          bytes[nb++] = (unsigned char)(0xF0 | (cp >> 18));
          bytes[nb++] = (unsigned char)(0x80 | ((cp >> 12) & 0x3F));
          bytes[nb++] = (unsigned char)(0x80 | ((cp >> 6) & 0x3F));
          bytes[nb++] = (unsigned char)(0x80 | (cp & 0x3F));
        }
        for (b = 0; b < nb; ++b) {
          static const char hex[] = "0123456789abcdef";
          char esc[5] = {'\\', 'x', 0, 0, 0};
          esc[2] = hex[bytes[b] >> 4];
          esc[3] = hex[bytes[b] & 15];
          path_add(&p, esc);
        }
      }
    }
    return fail(d, AEMC_MCU_UNKNOWN_FIELD, &p);
  }
  return AEMC_MCU_DECODED;
}

static aemc_mcu_reject required(decoder* d, size_t obj, const char* prefix, const char* name,
                                size_t* value) {
  *value = member(d, obj, name);
  if (*value == BAD) {
    path p = path_of(prefix);
    if (p.len > 0) path_add(&p, ".");
    path_add(&p, name);
    return fail(d, AEMC_MCU_MISSING_FIELD, &p);
  }
  return AEMC_MCU_DECODED;
}

static int is_number_at(const decoder* d, size_t i) {
  const unsigned b = d->c.p[i];
  return b == '-' || is_digit(b);
}

/* An integer in [lo, hi] (hi_u for uint64 fields: lo = 0 and hi_u the upper bound). */
static aemc_mcu_reject read_integer(decoder* d, size_t i, const path* at, int is_unsigned,
                                    int64_t lo, int64_t hi, uint64_t* out_u, int64_t* out_s) {
  number num;
  if (!is_number_at(d, i)) return fail(d, AEMC_MCU_WRONG_TYPE, at);
  (void)scan_number(&d->c, i, &num);
  if (!num.integer_literal || !num.fits) {
    const double v = number_value(&d->c, &num);
    if (v >= 18446744073709551616.0 || v < -9223372036854775808.0) {
      return fail(d, AEMC_MCU_OUT_OF_RANGE, at);
    }
    return fail(d, AEMC_MCU_WRONG_TYPE, at);
  }
  if (is_unsigned) {
    if (num.negative && num.magnitude != 0) return fail(d, AEMC_MCU_OUT_OF_RANGE, at);
    *out_u = num.magnitude;
    return AEMC_MCU_DECODED;
  }
  if (num.negative) {
    /* -2^63 <= value; magnitude <= 2^63 since it fits */
    const int64_t v = num.magnitude == (uint64_t)1 << 63 ? INT64_MIN : -(int64_t)num.magnitude;
    if (v < lo || v > hi) return fail(d, AEMC_MCU_OUT_OF_RANGE, at);
    *out_s = v;
    return AEMC_MCU_DECODED;
  }
  if (num.magnitude > (uint64_t)INT64_MAX || (int64_t)num.magnitude < lo ||
      (int64_t)num.magnitude > hi) {
    return fail(d, AEMC_MCU_OUT_OF_RANGE, at);
  }
  *out_s = (int64_t)num.magnitude;
  return AEMC_MCU_DECODED;
}

static aemc_mcu_reject read_uint(decoder* d, size_t i, const char* name, uint64_t* out) {
  const path at = path_of(name);
  int64_t unused = 0;
  return read_integer(d, i, &at, 1, 0, 0, out, &unused);
}

static aemc_mcu_reject read_int(decoder* d, size_t i, const char* name, int64_t lo, int64_t hi,
                                int64_t* out) {
  const path at = path_of(name);
  uint64_t unused = 0;
  return read_integer(d, i, &at, 0, lo, hi, &unused, out);
}

/* Elements of the validated array at i, counted. */
static size_t array_size(const decoder* d, size_t i) {
  size_t n = 0, k = skip_ws(&d->c, i + 1);
  if (d->c.p[k] == ']') return 0;
  for (;;) {
    ++n;
    k = skip_ws(&d->c, skip_value(&d->c, k));
    if (d->c.p[k] == ']') return n;
    k = skip_ws(&d->c, k + 1);
  }
}

/* A vector of exactly n numbers at i into out. */
static aemc_mcu_reject read_vector(decoder* d, size_t i, const path* at, size_t n,
                                   aemc_mcu_real* out) {
  size_t k, e;
  if (d->c.p[i] != '[') return fail(d, AEMC_MCU_WRONG_TYPE, at);
  if (array_size(d, i) != n) return fail(d, AEMC_MCU_WRONG_SIZE, at);
  e = skip_ws(&d->c, i + 1);
  for (k = 0; k < n; ++k) {
    number num;
    double v;
    path element = *at;
    path_add_index(&element, k);
    if (!is_number_at(d, e)) return fail(d, AEMC_MCU_WRONG_TYPE, &element);
    (void)scan_number(&d->c, e, &num);
    v = number_value(&d->c, &num);
    if (sizeof(aemc_mcu_real) < sizeof(double) && (v > (double)FLT_MAX || v < -(double)FLT_MAX)) {
      return fail(d, AEMC_MCU_OUT_OF_RANGE, &element); /* finite, but not as a float */
    }
    out[k] = (aemc_mcu_real)v;
    e = skip_ws(&d->c, skip_value(&d->c, e));
    e = skip_ws(&d->c, e + 1); /* past ',' (or ']' at the end) */
  }
  return AEMC_MCU_DECODED;
}

#define TRY(expr)                          \
  do {                                     \
    const aemc_mcu_reject r_ = (expr);     \
    if (r_ != AEMC_MCU_DECODED) return r_; \
  } while (0)

aemc_mcu_reject aemc_mcu_decode_cmd(const char* payload, size_t len, const aemc_mcu_config* config,
                                    aemc_mcu_cmd* out, aemc_mcu_decode_error* err) {
  static const char* const kCmdKeys[] = {"v",           "seq", "in_reply_to", "t_us",
                                         "apply_at_us", "u",   "horizon",     "valid_us"};
  static const char* const kHorizonKeys[] = {"dt_us", "u"};
  decoder d;
  size_t root, end, v, at;
  uint64_t unused_u;
  int64_t version, unused_s;
  const path whole = path_of("");
  d.err = err;
  d.c.p = (const unsigned char*)payload;
  d.c.n = len;
  d.c.reason = AEMC_MCU_DECODED;
  if (payload == NULL || config == NULL || out == NULL) {
    return fail(&d, AEMC_MCU_MALFORMED_JSON, &whole);
  }
  if (config->nu < 1 || config->nu > AEMC_MCU_MAX_NU) { /* a config aemc_mcu_init() refuses */
    const path p = path_of("u");
    return fail(&d, AEMC_MCU_WRONG_SIZE, &p);
  }
  if (len > AEMC_MCU_MAX_PAYLOAD) return fail(&d, AEMC_MCU_TOO_LARGE, &whole);
  root = 0;
  if (len >= 3 && d.c.p[0] == 0xEF && d.c.p[1] == 0xBB && d.c.p[2] == 0xBF) root = 3; /* BOM */
  end = scan_value(&d.c, root, 0);
  if (end == BAD) return fail(&d, d.c.reason, &whole);
  if (skip_ws(&d.c, end) != len) return fail(&d, AEMC_MCU_MALFORMED_JSON, &whole);
  root = skip_ws(&d.c, root);
  if (d.c.p[root] != '{') return fail(&d, AEMC_MCU_NOT_OBJECT, &whole);

  TRY(required(&d, root, "", "v", &v));
  {
    /* Any 64-bit integer other than 1 is a wrong version, a non-integer is refused as such. */
    const path p = path_of("v");
    number num;
    if (is_number_at(&d, v)) (void)scan_number(&d.c, v, &num);
    if (is_number_at(&d, v) && num.integer_literal && num.fits) {
      if (num.negative || num.magnitude != 1) return fail(&d, AEMC_MCU_WRONG_VERSION, &p);
    } else {
      TRY(read_int(&d, v, "v", INT64_MIN, INT64_MAX, &version));
    }
  }
  TRY(check_keys(&d, root, "", kCmdKeys, sizeof kCmdKeys / sizeof kCmdKeys[0]));
  TRY(required(&d, root, "", "seq", &at));
  TRY(read_uint(&d, at, "seq", &out->seq));
  TRY(required(&d, root, "", "in_reply_to", &at));
  TRY(read_uint(&d, at, "in_reply_to", &unused_u));
  TRY(required(&d, root, "", "t_us", &at));
  TRY(read_int(&d, at, "t_us", INT64_MIN, INT64_MAX, &unused_s));
  TRY(required(&d, root, "", "apply_at_us", &at));
  TRY(read_int(&d, at, "apply_at_us", 0, INT64_MAX, &out->apply_at_us));
  TRY(required(&d, root, "", "u", &at));
  {
    const path p = path_of("u");
    TRY(read_vector(&d, at, &p, config->nu, out->u));
  }
  out->nu = config->nu;
  out->horizon_dt_us = 0;
  out->horizon_len = 0;
  at = member(&d, root, "horizon");
  if (at != BAD) {
    const size_t h = at;
    const size_t max_h =
        config->max_horizon < AEMC_MCU_MAX_HORIZON ? config->max_horizon : AEMC_MCU_MAX_HORIZON;
    size_t n, k, e;
    path p = path_of("horizon");
    if (d.c.p[h] != '{') return fail(&d, AEMC_MCU_WRONG_TYPE, &p);
    TRY(check_keys(&d, h, "horizon", kHorizonKeys, 2));
    TRY(required(&d, h, "horizon", "dt_us", &at));
    TRY(read_int(&d, at, "horizon.dt_us", 1, INT64_MAX, &out->horizon_dt_us));
    TRY(required(&d, h, "horizon", "u", &at));
    p = path_of("horizon.u");
    if (d.c.p[at] != '[') return fail(&d, AEMC_MCU_WRONG_TYPE, &p);
    n = array_size(&d, at);
    if (n < 1 || n > max_h) return fail(&d, AEMC_MCU_WRONG_SIZE, &p);
    e = skip_ws(&d.c, at + 1);
    for (k = 0; k < n; ++k) {
      path row = p;
      path_add_index(&row, k);
      TRY(read_vector(&d, e, &row, config->nu, out->horizon + k * config->nu));
      e = skip_ws(&d.c, skip_value(&d.c, e));
      e = skip_ws(&d.c, e + 1);
    }
    out->horizon_len = n;
  }
  TRY(required(&d, root, "", "valid_us", &at));
  TRY(read_int(&d, at, "valid_us", 1, INT64_MAX, &out->valid_us));
  if (err != NULL) {
    err->reason = AEMC_MCU_DECODED;
    err->field[0] = '\0';
  }
  return AEMC_MCU_DECODED;
}

const char* aemc_mcu_reject_name(aemc_mcu_reject r) {
  switch (r) {
    case AEMC_MCU_DECODED:
      return "decoded";
    case AEMC_MCU_TOO_LARGE:
      return "too_large";
    case AEMC_MCU_MALFORMED_JSON:
      return "malformed_json";
    case AEMC_MCU_NOT_OBJECT:
      return "not_object";
    case AEMC_MCU_WRONG_VERSION:
      return "wrong_version";
    case AEMC_MCU_MISSING_FIELD:
      return "missing_field";
    case AEMC_MCU_UNKNOWN_FIELD:
      return "unknown_field";
    case AEMC_MCU_WRONG_TYPE:
      return "wrong_type";
    case AEMC_MCU_NON_FINITE:
      return "non_finite";
    case AEMC_MCU_OUT_OF_RANGE:
      return "out_of_range";
    case AEMC_MCU_WRONG_SIZE:
      return "wrong_size";
  }
  return "unknown";
}

/* ---- meas ---- */

typedef struct writer {
  char* buf;
  size_t cap, len;
  int ok;
} writer;

static void put(writer* w, const char* s) {
  while (*s != '\0') {
    if (w->len + 1 >= w->cap) {
      w->ok = 0;
      return;
    }
    w->buf[w->len++] = *s++;
  }
}

static void put_u64(writer* w, uint64_t v) {
  char digits[24];
  size_t n = 0;
  do {
    digits[n++] = (char)('0' + v % 10);
    v /= 10;
  } while (v != 0);
  while (n > 0) {
    const char one[2] = {digits[--n], 0};
    put(w, one);
  }
}

static void put_i64(writer* w, int64_t v) {
  if (v < 0) {
    put(w, "-");
    put_u64(w, (uint64_t)0 - (uint64_t)v);
  } else {
    put_u64(w, (uint64_t)v);
  }
}

/* x 10^s in steps that neither overflow nor underflow early (|s| <= 700). */
static double scale10(double x, long s) {
  while (s > 300) {
    x *= 1e300;
    s -= 300;
  }
  while (s < -300) {
    x /= 1e300;
    s += 300;
  }
  return s >= 0 ? x * pow10_of(s) : x / pow10_of(-s);
}

/* 10^p <= x < 10^(p+1) for a finite x > 0, from its binary exponent (IEEE double bits). */
static long decimal_exponent(double x) {
  union {
    double d;
    uint64_t u;
  } bits;
  long e2, p;
  bits.d = x;
  e2 = (long)((bits.u >> 52) & 0x7FF) - 1023;
  if (e2 == -1023) e2 = -1074;     /* subnormal: at least 2^-1074 */
  p = (e2 * 30103L) / 100000L - 1; /* log10(2) = 0.30103: p is at most 1 too small */
  if (e2 < 0) p -= 1;
  while (p < 308 && scale10(x, -(p + 1)) >= 1) ++p;
  return p;
}

/* d.dddddddddddddddde<p>, 17 significant digits with trailing zeros cut: reads back to within
 * a few ulps (the scaling by a power of ten rounds once or twice). */
static void put_double(writer* w, double x) {
  long p;
  uint64_t m;
  char digits[18];
  int k, last;
  if (x < 0 || (x == 0 && 1 / x < 0)) {
    put(w, "-");
    x = -x;
  }
  if (x == 0) {
    put(w, "0.0");
    return;
  }
  p = decimal_exponent(x);
  /* x 10^(16 - p) into [1e16, 1e17) */
  x = scale10(x, 16 - p);
  m = (uint64_t)(x + 0.5);
  if (m >= 100000000000000000ULL) {
    m = (m + 5) / 10;
    ++p;
  }
  for (k = 16; k >= 0; --k) {
    digits[k] = (char)('0' + m % 10);
    m /= 10;
  }
  for (last = 16; last > 1 && digits[last] == '0'; --last) {
  }
  digits[last + 1] = '\0';
  {
    const char lead[2] = {digits[0], 0};
    put(w, lead);
  }
  put(w, ".");
  put(w, digits + 1);
  if (p != 0) {
    put(w, "e");
    put_i64(w, p);
  }
}

size_t aemc_mcu_encode_meas(const aemc_mcu_meas_header* h, const double* y, size_t ny, unsigned ch,
                            char* buf, size_t cap) {
  writer w;
  size_t k;
  if (h == NULL || buf == NULL || cap == 0 || ch > 15 || (ny > 0 && y == NULL)) return 0;
  for (k = 0; k < ny; ++k) {
    const double z = y[k] - y[k];
    if (z != z) return 0; /* NaN or infinity */
  }
  w.buf = buf;
  w.cap = cap;
  w.len = 0;
  w.ok = 1;
  put(&w, "{");
  if (h->has_applied) {
    put(&w, "\"applied\":{\"seq\":");
    put_u64(&w, h->applied_seq);
    put(&w, ",\"t_us\":");
    put_i64(&w, h->applied_t_us);
    put(&w, "},");
  }
  if (ch != 0) {
    put(&w, "\"ch\":");
    put_u64(&w, ch);
    put(&w, ",");
  }
  put(&w, "\"seq\":");
  put_u64(&w, h->seq);
  put(&w, ",\"t_us\":");
  put_i64(&w, h->t_us);
  put(&w, ",\"v\":1,\"y\":[");
  for (k = 0; k < ny; ++k) {
    if (k > 0) put(&w, ",");
    put_double(&w, y[k]);
  }
  put(&w, "]}");
  if (!w.ok) return 0;
  buf[w.len] = '\0';
  return w.len;
}
